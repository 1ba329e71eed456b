# DB-MTL (Lin et al. 2023): log losses + moving-average gradients scaled to the largest one's norm.
_target_: mtlpose.weighting.db_mtl.DBMTL
beta: 0.9            # moving-average coefficient at step 1 ...
beta_sigma: 0.5      # ... decaying as beta / t^beta_sigma (LibMTL's DB_beta, DB_beta_sigma)
