# A relaunch reuses a FINISHED run of the same config only when the same code trained it on the same
# data (the code_hash and data_hash tags); a resume point of other code is set aside, not resumed.
mode: same_code
