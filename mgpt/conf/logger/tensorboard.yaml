# TensorBoard event files in <run>/tb (needs `pip install 'mgpt[tensorboard]'`).
kind: tensorboard
