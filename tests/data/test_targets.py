import numpy as np

from mtlpose.data.targets import bbox_from_keypoints, map_size


def test_value_bbox_from_keypoints_clipped():
    box = bbox_from_keypoints(np.array([[5.0, 7.0], [20.0, 3.0], [-4.0, 30.0]]), 25, 25)
    assert box.tolist() == [0.0, 3.0, 20.0, 25.0]


def test_value_map_size_ceil():
    assert map_size(130, 128, 4) == (33, 32)
