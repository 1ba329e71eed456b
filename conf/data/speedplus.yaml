# SPEED+ (Park et al. 2022; Stanford SLAB / ESA): train and validate on synthetic/, test on the
# hardware-in-the-loop domains, each logged as test/<domain>/<code>/... Point data.root at the
# download (the folder holding camera.json, synthetic/, lightbox/ and sunlamp/); data.root is
# required (the experiment profiles point it at our renders):
#   mtlpose-train data=speedplus data.root=/data/speedplus tasks=h image_size=[768,512]
# camera.json's distCoeffs are used wherever geometry meets pixels (labels, PnP, figures).
# SPEED+ ships no keypoints: the 11 public Tango keypoints are in tango_keypoints_11.json.
defaults:
  - default
  - _self_
train: synthetic/train
validation: synthetic/validation   # SPEED+'s 80/20 split; null holds out `holdout` of train
test:
  lightbox: lightbox/test
  sunlamp: sunlamp/test
keypoints_path: ${paths.root}/conf/data/tango_keypoints_11.json
