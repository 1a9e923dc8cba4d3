# A few thousand parameters: the CPU size of tests and the quickstart (EvaluatorConfig.tiny()).
preset: tiny
embed_dim: 16
word_dim: 8
text_hidden: 16
movement_hidden: 16
movement_latent: 16
motion_hidden: 24
# In a 16-d space a margin of 10 lets training settle on "every pair 5 apart"; 2 keeps a tiny
# evaluator learning.
margin: 2.0
