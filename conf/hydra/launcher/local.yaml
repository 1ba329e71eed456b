# Sequential, in-process (Hydra's basic launcher): the default, and what a laptop needs.
defaults:
  - basic
