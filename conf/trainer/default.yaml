# Lightning Trainer arguments (CPU or a single GPU, picked automatically).
accelerator: auto
devices: 1
strategy: auto             # ddp_spawn for several devices in one process (inside a multirun too);
                           # plain ddp through SLURM tasks or torchrun (see the README)
sync_batchnorm: false
max_epochs: 40
precision: 32-true
log_every_n_steps: 10
num_sanity_val_steps: 0
check_val_every_n_epoch: 1
enable_progress_bar: false
enable_model_summary: false
limit_train_batches: 1.0    # a fraction or a batch count per epoch
limit_val_batches: 1.0
