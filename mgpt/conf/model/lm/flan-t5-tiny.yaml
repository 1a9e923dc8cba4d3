# CPU test size of the T5 v1.1 / Flan-T5 architecture (gated-GELU, untied output layer).
preset: flan-t5-tiny
