"""blockrl.encoders: 3D object-centric scene models (OSRT and the 3D block-slot representation).

API (other parts code against this):

- :class:`SceneModel` (``nn.Module``)
    - ``encode(pixels [B,V,H,W,3] float in [0,1] or uint8, cam_extrinsics [B,V,4,4], cam_intrinsics [B,V,3,3])
      -> slots [B,N,D]`` (float32) for any number of views V, seen or unseen cameras (OpenCV camera-to-world,
      :mod:`blockrl.envs.cameras`). Under ``torch.no_grad()`` the image-independent ray part of the first conv is
      cached per camera set (fixed RL cameras pay it once).
    - ``render(slots, ray_origins [B,R,3], ray_dirs [B,R,3], chunk=None) -> (rgb [B,R,3] in [0,1],
      slot_weights [B,R,N])``, ``chunk`` rays at a time (default ``render_chunk``) for full images.
    - ``layout -> SlotLayout``: background slot 0, agent slots ``1..num_agent_slots`` (none when 0, clevr3d),
      objects the rest; ``num_blocks`` = M for block-slot models, ``None`` for OSRT. ``set_layout`` adopts an
      analysed layout (``position_blocks``).
    - ``loss(batch) -> dict(loss, recon, mask_bg, mask_agent, psnr)`` on a :func:`blockrl.data.make_loader` batch
      (``input_pixels, input_extrinsics, input_intrinsics, target_origins, target_dirs, target_rgb, target_seg``).
    - ``config`` (plain dict of constructor args), ``save(path, step=0, analysis=None)``.
- :func:`build_scene_model(cfg, **overrides)`: the ``_target_`` of ``conf/encoder/*.yaml`` (dict/DictConfig);
  ``checkpoint: PATH`` loads a pretrained encoder instead.
- :func:`load_encoder(path)` (alias ``load_scene_model``): checkpoint dict ``{config, model, layout, step,
  [analysis]}`` (``blockrl.utils.io``, ``weights_only=True``) whose ``config`` keeps its ``_target_``, so the
  stored class is rebuilt, a user's own included; configs without ``_target_`` (older checkpoints) load as
  SceneModel. A mismatched or corrupt checkpoint raises ``ValueError``. See :mod:`.checkpoint`.
- :func:`build_encoder(enc_cfg)`: the frozen encoder of an RL run: ``checkpoint: PATH`` loads it, else the
  config is instantiated (``encoder=state``); ``layout: PATH`` adopts the ``layout.json`` of a
  ``blockrl-analyze`` run (:mod:`.build`).
- :class:`~blockrl.encoders.transform.EncoderTransform`: any such encoder as a TorchRL transform.

Any module can be an encoder: RL needs ``.layout`` and ``encode(pixels, cam_extrinsics, cam_intrinsics)`` (image)
or ``encode_state``/``encode_goal`` (state); ``blockrl-pretrain`` also needs ``loss(batch) -> dict(loss, ...)``
and ``render(slots, ray_origins, ray_dirs, chunk=None) -> (rgb, slot_weights)``, and adopting an analysed layout
needs ``set_layout(layout)``.

Configs (``conf/encoder/``): ``osrt`` (OSRT baseline), ``blockslot`` (ours), ``blockslot_vanilla`` and
``blockslot_allblock`` (App. B.4 ablations), ``setlatent`` (non-object-centric baseline); M, K and the mask-loss
weights are plain overrides (``encoder.num_blocks=16 encoder.num_prototypes=32 encoder.lambda_bg=0.1``).

Parts: :mod:`.ray_encoding` (sin/cos octaves), :mod:`.srt` (conv stem + transformer), :mod:`.slot_attention`,
:mod:`.block_slot` (Eq. 6/7, concept memory), :mod:`.decoder` (Slot Mixer), :mod:`.layout` (SlotLayout and
``layout.json``), :mod:`.checkpoint`, :mod:`.build` (an RL run's frozen encoder), :mod:`.state` (the oracle),
:mod:`.transform` (the TorchRL transform). Analytic test scenes are :mod:`blockrl.data.synthetic`.
"""
from blockrl.encoders.build import build_encoder
from blockrl.encoders.checkpoint import load_encoder
from blockrl.encoders.layout import SlotLayout
from blockrl.encoders.scene_model import SLOT_UPDATES, SceneModel, build_scene_model, load_scene_model

__all__ = ["SLOT_UPDATES", "SceneModel", "SlotLayout", "build_encoder", "build_scene_model", "load_encoder",
           "load_scene_model"]
