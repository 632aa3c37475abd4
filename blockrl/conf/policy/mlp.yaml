# policy=mlp: flattened (non-background) slots + goal slots -> MLP (baseline for unstructured latents).
_target_: blockrl.policies.MLPPolicy
action_dim: 3
mlp_hidden: ${scale.policy.flat_mlp_hidden}
num_layers: ${scale.policy.head_layers}
deactivate_vmap: false
actor_objects: null    # probe: object slots the actor sees (the first N; null: all). Not in the paper
critic_objects: null   # probe: object slots the critic sees (the first N; null: all). Not in the paper
critic_form: flat      # probe: flat (the critic over the whole scene) | per_object (a mean of its value per object)
per_object_static: keep  # per_object only: keep | zero the terms' object static blocks (identity=index: the index tag)
