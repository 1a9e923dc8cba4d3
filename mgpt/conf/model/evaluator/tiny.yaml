# Same values as EvaluatorConfig.tiny() (tests compare them).
preset: tiny
embed_dim: 16
word_dim: 8
text_hidden: 16
movement_hidden: 16
movement_latent: 16
motion_hidden: 24
margin: 2.0
