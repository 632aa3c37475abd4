# scale=small: sizes of every part at this scale; sections are read by each part's config via ${scale.<part>...}
name: small
policy:  # blockrl.policies (conf/policy/*.yaml)
  embed_dim: 64
  num_heads: 4
  mlp_hidden: 128
  head_layers: 3
