# Nash-MTL (Navon et al. 2022): the Nash bargaining update, alpha * (G alpha) = 1 on G / ||G||_F.
_target_: mtlpose.weighting.nash_mtl.NashMTL
eps: 1.0e-12          # a task gradient with squared norm below eps x the largest counts as zero
