# DualProj (Lopez-Paz & Ranzato 2017, GEM's projection): the mean gradient projected onto the dual cone of all (TorchJD).
_target_: mtlpose.weighting.torchjd.TorchJD
method: DualProjWeighting  # torchjd.aggregation; its QP solved by quadprog (the quadprog-projector extra)
scale: mean                # pref_vector 1/T (TorchJD's default): weights x T, EW's sum scale
projector:                 # TorchJD's QP solver (quadprog)
  _target_: torchjd.linalg.QuadprogProjector
  norm_eps: 0.0            # TorchJD's 1e-4 gives EW when the squared norms sum below it: an absolute scale, where
                           # the projection is scale-invariant (an all-zero Gramian gives EW in any case)
  reg_eps: 1.0e-4          # added to the Gramian divided by its trace (TorchJD's default)
