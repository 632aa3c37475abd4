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
critic: bt              # the critic network: bt (the paper) | eit (EIT's critic beside the BT actor; see README)
slot_tokens: agents     # self-attention tokens beside h_n: agents (agent slots now/goal) | all (+ object slots now/goal; README)
matcher: auto
deactivate_vmap: true
