"""The configs shipped with vswarm-train: the model cfg and the training presets (package data)."""
