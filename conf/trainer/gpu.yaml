# One GPU with bf16 mixed precision (no loss scaler; the anchor losses run in fp32 anyway).
defaults:
  - default
accelerator: gpu
precision: bf16-mixed
benchmark: true
