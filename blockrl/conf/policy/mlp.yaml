# policy=mlp: flattened (non-background) slots + goal slots -> MLP (baseline for unstructured latents).
_target_: blockrl.policies.MLPPolicy
action_dim: 3
mlp_hidden: ${scale.policy.flat_mlp_hidden}
num_layers: ${scale.policy.head_layers}
deactivate_vmap: false
