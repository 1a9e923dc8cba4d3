# The built-in procedural dataset, as written by launch/quickstart.sh.
shards: data/procedural/shards
