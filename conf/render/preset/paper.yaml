# @package _global_
# The paper-like setup (same as no preset, named for sweeps over presets).
name: paper
