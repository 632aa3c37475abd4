# policy=eit: ECRL's Entity Interaction Transformer (baseline). Sizes per scale (paper: embed 64, 8 heads, MLP 256).
# Instantiates blockrl.policies.EITPolicy; build nets with factory.make_actor(layout) / make_critic(layout).
_target_: blockrl.policies.EITPolicy
action_dim: 3
embed_dim: ${scale.policy.embed_dim}
num_heads: ${scale.policy.num_heads}
mlp_hidden: ${scale.policy.mlp_hidden}
head_layers: ${scale.policy.head_layers}
critic: eit             # the critic network: eit (the paper) | mlp (the flat MLP critic; not in the paper)
critic_mlp_hidden: ${scale.policy.flat_mlp_hidden}  # critic=mlp's width
deactivate_vmap: true  # recommended TD3Loss(deactivate_vmap=...) for this policy
actor_objects: null    # probe: object slots the actor sees (the first N; null: all). Not in the paper
critic_objects: null   # probe: object slots the critic sees (the first N; null: all). Not in the paper
critic_form: flat      # probe: flat (the critic over the whole scene) | per_object (a mean of its value per object)
per_object_static: keep  # per_object only: keep | zero the terms' object static blocks (identity=index: the index tag)
