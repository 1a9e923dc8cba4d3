# CPU test size of the T5 v1.0 architecture.
preset: tiny
