# encoder=myenc: a user's own encoder class (extpkg.tiny.TinyEncoder), found through
# hydra.searchpath=[file://<this conf folder>] with extpkg importable (PYTHONPATH).
_target_: extpkg.tiny.TinyEncoder
name: myenc
checkpoint: null
layout: null
num_slots: 4
slot_dim: 8
num_blocks: 2
hidden: 16
