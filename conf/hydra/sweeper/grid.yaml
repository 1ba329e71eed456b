# Hydra's basic sweeper (the product of `params`), further products (`also`) and `extra` cells after it: hydra_plugins.mtlpose_grid_sweeper.grid_sweeper.
_target_: hydra_plugins.mtlpose_grid_sweeper.grid_sweeper.GridSweeper
max_batch_size: null
params: null
also: []
extra: []
