import numpy as np

from mtlpose.data.targets import bbox_from_keypoints, build_heatmaps, build_mask, map_size


def test_value_heatmap_hand_made():
    # keypoint at input (10, 6), stride 4 -> map (2.5, 1.5): the centre of cell (col 2, row 1)
    maps = build_heatmaps(np.array([[10.0, 6.0]]), np.array([True]), (5, 4), stride=4, sigma=2.0)
    assert maps.shape == (1, 4, 5)
    assert maps[0, 1, 2] == 1.0
    assert np.isclose(maps[0, 1, 3], np.exp(-1 / 8))  # one cell right: d^2 = 1, 2 sigma^2 = 8
    assert np.isclose(maps[0, 3, 0], np.exp(-(4 + 4) / 8))  # two cells down, two left
    assert maps[0].argmax() == 1 * 5 + 2


def test_value_heatmap_invisible_and_outside_are_zero():
    kp = np.array([[10.0, 6.0], [10.0, 6.0], [-3.0, 5.0]])
    maps = build_heatmaps(kp, np.array([True, False, True]), (5, 4), stride=4, sigma=2.0)
    assert maps[0].max() == 1.0 and not maps[1].any() and not maps[2].any()


def test_value_bbox_from_keypoints_clipped():
    box = bbox_from_keypoints(np.array([[5.0, 7.0], [20.0, 3.0], [-4.0, 30.0]]), 25, 25)
    assert box.tolist() == [0.0, 3.0, 20.0, 25.0]


def test_value_mask_area_resize():
    m = np.zeros((8, 8), np.uint8)
    m[:4, :6] = 255  # 2x2 blocks: top row fully on in the first 3 columns
    out = build_mask(m, (4, 4))
    expected = np.zeros((1, 4, 4), np.float32)
    expected[0, :2, :3] = 1
    assert np.array_equal(out, expected)


def test_value_map_size_ceil():
    assert map_size(130, 128, 4) == (33, 32)
