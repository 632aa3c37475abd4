# policy=bt: Block Transformer (paper Sec. 2.2, App. A.1). Needs a block layout with position blocks known.
# matcher: auto (vectorised brute force for K <= 6 objects, scipy Hungarian above) | bruteforce | scipy
_target_: blockrl.policies.BTPolicy
action_dim: 3
embed_dim: ${scale.policy.embed_dim}
num_heads: ${scale.policy.num_heads}
mlp_hidden: ${scale.policy.mlp_hidden}
head_layers: ${scale.policy.head_layers}
self_layers: 1          # self-attention layers over [objects, agent now/goal, action] (App. A.1: 1)
action_encoder: linear  # critic's action token: linear (App. A.1) | mlp (EIT's action MLP)
critic: bt              # the critic network: bt (the paper) | eit (EIT's critic beside the BT actor; an ablation)
                        # | mlp (the flat MLP critic; not in the paper)
critic_mlp_hidden: ${scale.policy.flat_mlp_hidden}  # critic=mlp's width
# self-attention tokens beside h_n: all (+ the current and matched goal object slots) | agents (the agent slots only).
# App. A.1 feeds that stage "the slots extracted from current and goal observations"; `all` reads it as every
# foreground slot. With `agents` the actor lost the current object's position and BT never learned 1-object push
# (docs/results/2026-12-16-bt-diagnosis.md); `all` is the reading that learns, at every scale.
slot_tokens: all
matcher: auto
deactivate_vmap: true
actor_objects: null    # probe: object slots the actor sees (the first N; null: all). Not in the paper
critic_objects: null   # probe: object slots the critic sees (the first N; null: all). Not in the paper
critic_form: flat      # probe: flat (the critic over the whole scene) | per_object (a mean of its value per object)
per_object_static: keep  # per_object only: keep | zero the terms' object static blocks (identity=index: the index tag)
