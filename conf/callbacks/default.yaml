# What a training run records, one Lightning callback each (mtlpose.training.callbacks); null one
# out to drop it, e.g. callbacks.references=null.
references:                  # label prior (always) and the untrained network (eval_untrained) on the test set
  _target_: mtlpose.training.callbacks.References
  out_dir: ${paths.output_dir}
  untrained: ${eval_untrained}
params:                      # the run's curated parameters (MLflow params), logged once
  _target_: mtlpose.training.callbacks.RunParams
  data_root: ${data.root}
  params:
    weighting: ${hydra:runtime.choices.weighting}
    seed: ${seed}
    image_size: ${image_size}
    backbone: ${model.backbone.name}
    pretrained: ${model.backbone.pretrained}
    freeze: ${model.backbone.freeze}
    bifpn_width: ${model.neck.width}
    bifpn_depth: ${model.neck.depth}
    epochs: ${trainer.max_epochs}
    batch_size: ${data.batch_size}
    lr: ${model.optim.lr}
    weight_decay: ${model.optim.weight_decay}
    grad_clip: ${model.optim.grad_clip}
    data_root: ${data.root}
    precision: ${trainer.precision}
timings:
  _target_: mtlpose.training.callbacks.Timings
epochs:                      # epochs.csv (runs.EPOCHS_FILE): the epoch means and validation summaries, one row per epoch
  _target_: mtlpose.training.callbacks.EpochCurve
  path: ${paths.output_dir}/epochs.csv
test_outputs:                # per-image CSV, metrics.json, qualitative figure, weights, all as artifacts
  _target_: mtlpose.training.callbacks.TestOutputs
  out_dir: ${paths.output_dir}
  log_model: ${tracking.log_model}
checkpoint:                  # resume point: the last epoch's, once (last.ckpt links to it); deleted when the run FINISHED
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints   # runs.CHECKPOINTS_DIR
  filename: "epoch{epoch:03d}"
  auto_insert_metric_name: false
  save_last: link
  save_top_k: 1
