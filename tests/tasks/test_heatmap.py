import numpy as np
import pytest
import torch
from hydra.errors import InstantiationException
from kornia.geometry.conversions import axis_angle_to_quaternion

from mtlpose.data.dataset import DataInfo
from mtlpose.data.toy import TOY_KEYPOINTS
from mtlpose.geometry import Camera, project_body_points, quaternion_to_rotation_matrix, speed_score
from mtlpose.tasks.heatmap import build_heatmaps, decode_heatmaps, heatmap_loss, solve_pnp
from mtlpose.training.module import load_tasks


def make_task(**kw):
    (t,) = load_tasks(["heatmap"], {"heatmap": kw})
    t.setup(DataInfo(18, TOY_KEYPOINTS, (128, 128), ("mask",)))
    return t


def random_pose(seed):
    g = torch.Generator().manual_seed(seed)
    aa = torch.randn(1, 3, generator=g, dtype=torch.float64)
    q = axis_angle_to_quaternion(aa)[0]
    t = torch.tensor([0.3, -0.2, 6.0], dtype=torch.float64) + 0.2 * torch.randn(
        3, generator=g, dtype=torch.float64
    )
    return q, t


@pytest.mark.parametrize("seed", range(5))
def test_value_exact_keypoints_pnp_speed_below_1e6(seed):
    K = Camera(512, 512, 35.0).K
    q, t = random_pose(seed)
    kp = project_body_points(TOY_KEYPOINTS, q, t, K).numpy()
    R, t_hat = solve_pnp(TOY_KEYPOINTS, kp, K, ransac_px=2.0)
    s = speed_score(torch.from_numpy(R), torch.from_numpy(t_hat), quaternion_to_rotation_matrix(q), t)
    assert s["speed"].item() < 1e-6


def test_value_decode_inverts_target_building():
    rng = np.random.default_rng(0)
    kp = rng.uniform(12, 116, size=(18, 2))
    maps = torch.from_numpy(build_heatmaps(kp, np.ones(18, bool), (32, 32), 4, 2.0))[None]
    dec, val = decode_heatmaps(maps, (4.0, 4.0))
    assert np.abs(dec[0].numpy() - kp).max() < 0.02  # sub-pixel, no half-cell bias
    assert (val > 0.85).all()


def test_value_decode_border_peak_is_cell_centre():
    maps = torch.zeros(1, 1, 4, 4)
    maps[0, 0, 0, 3] = 1.0
    dec, _ = decode_heatmaps(maps, (4.0, 4.0))
    assert dec[0, 0].tolist() == [14.0, 2.0]


def test_value_loss_sum_reduction():
    pred, target = torch.zeros(2, 3, 4, 4), torch.zeros(2, 3, 4, 4)
    target[0, 0, 1, 1] = 1.0
    assert heatmap_loss(pred, target, "sum").item() == pytest.approx(1 / 6)
    assert heatmap_loss(pred, target, "mean").item() == pytest.approx(1 / 96)


def test_value_decode_pose_and_failure():
    task = make_task()
    K = torch.from_numpy(Camera(128, 128, 35.0).K).float()
    q, t = random_pose(1)
    kp = project_body_points(TOY_KEYPOINTS, q, t, K.double()).numpy()
    good = torch.from_numpy(build_heatmaps(kp, np.ones(18, bool), (32, 32), 4, 2.0))
    flat = torch.full_like(good, 0.05)  # no peak above the lowest threshold: a failure
    batch = {
        "image": torch.zeros(2, 3, 128, 128),
        "K": K.expand(2, 3, 3),
        "q": q.float().expand(2, 4),
        "t": t.float().expand(2, 3),
        "keypoints": torch.from_numpy(kp).float().expand(2, 18, 2),
        "visible": torch.ones(2, 18, dtype=torch.bool),
    }
    dec = task.decode(torch.stack([good, flat]), batch)
    assert dec["ok"].tolist() == [True, False]
    m = task.metrics(dec, batch)
    assert m["speed"][0] < 1e-2
    assert m["failure"].tolist() == [0.0, 1.0]
    assert m["rot_rad"][1] == pytest.approx(np.pi) and m["trans_rel"][1] == pytest.approx(1.0)
    summary = task.summarize(m)
    assert summary["failures"] == 1.0


def test_error_min_keypoints():
    with pytest.raises(InstantiationException, match="at least 4"):
        make_task(min_keypoints=3)


def test_value_implausible_solution_is_failure():
    task = make_task(max_depth_m=3.0)  # the target is at about 6 m
    K = torch.from_numpy(Camera(128, 128, 35.0).K).float()
    q, t = random_pose(2)
    kp = project_body_points(TOY_KEYPOINTS, q, t, K.double()).numpy()
    maps = torch.from_numpy(build_heatmaps(kp, np.ones(18, bool), (32, 32), 4, 2.0))[None]
    batch = {"image": torch.zeros(1, 3, 128, 128), "K": K[None]}
    assert not task.decode(maps, batch)["ok"].item()
    assert make_task().decode(maps, batch)["ok"].item()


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
