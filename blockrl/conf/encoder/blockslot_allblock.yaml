# encoder=blockslot_allblock: App. B.4 ablation: every slot (bg and agent too) block-slot updated, with the mask losses.
# Built by hydra.utils.instantiate (name, checkpoint, layout are blockrl's keys) -> blockrl.encoders.SceneModel.
# RL: encoder.checkpoint=PATH (a blockrl-pretrain checkpoint) loads the pretrained model, rebuilt through the
# _target_ stored in it; encoder.layout=DIR (a blockrl-analyze output folder) adopts the layout found there
# (position blocks, which policy=bt reads). clevr3d (no robot): encoder.num_agent_slots=0 encoder.num_slots=4
_target_: blockrl.encoders.build_scene_model
name: blockslot_allblock
checkpoint: null
layout: null
num_slots: ${scale.encoder.num_slots}
slot_dim: ${scale.encoder.slot_dim}
num_agent_slots: 1
slot_update: all_blockslot
num_blocks: ${scale.encoder.num_blocks}
num_prototypes: ${scale.encoder.num_prototypes}
slot_iters: ${scale.encoder.slot_iters}
slot_init: learned      # learned (OSRT: fixed learned starts) | gaussian (Locatello et al.: sampled in training, mean in eval)
memory_readout: replace  # concept-memory readout: replace (the paper) | residual (block + readout)
memory_norm: true        # layer-norm the prototypes before the readout, as SysBinder reads its memory (the paper is
                         # silent); false: raw prototypes, whose soft readout collapses the object slots onto each other
slot_mlp_hidden: ${scale.encoder.slot_mlp_hidden}
ray_encoding: ${scale.encoder.ray_encoding}
encoder: ${scale.encoder.srt}
decoder: ${scale.encoder.decoder}
lambda_bg: ${scale.encoder.lambda_mask}
lambda_agent: ${scale.encoder.lambda_mask}
mask_loss: ${scale.encoder.mask_loss}  # paper (Eq. 4, mean over rays) | balanced (Eq. 4, role and other rays averaged apart) | bce
render_chunk: 8192
