# encoder=setlatent: non-object-centric baseline: the OSRT pipeline with plain cross-attention latents (no slot
# competition, so no object binding), no mask losses; its slot roles and layout are nominal.
# Built by hydra.utils.instantiate (name, checkpoint, layout are blockrl's keys) -> blockrl.encoders.SceneModel.
# RL: encoder.checkpoint=PATH (a blockrl-pretrain checkpoint) loads the pretrained model, rebuilt through the
# _target_ stored in it; encoder.layout=DIR (a blockrl-analyze output folder) adopts the layout found there
# (position blocks, which policy=bt reads). clevr3d (no robot): encoder.num_agent_slots=0 encoder.num_slots=4
_target_: blockrl.encoders.build_scene_model
name: setlatent
checkpoint: null
layout: null
num_slots: ${scale.encoder.num_slots}
slot_dim: ${scale.encoder.slot_dim}
num_agent_slots: 1
slot_update: vanilla
num_blocks: ${scale.encoder.num_blocks}
num_prototypes: ${scale.encoder.num_prototypes}
slot_iters: ${scale.encoder.slot_iters}
slot_init: learned      # learned (OSRT: fixed learned starts) | gaussian (Locatello et al.: sampled in training, mean in eval)
slot_mlp_hidden: ${scale.encoder.slot_mlp_hidden}
ray_encoding: ${scale.encoder.ray_encoding}
encoder: ${scale.encoder.srt}
decoder: ${scale.encoder.decoder}
lambda_bg: 0.0
lambda_agent: 0.0
render_chunk: 8192
slot_competition: false
