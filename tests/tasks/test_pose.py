import math

import pytest
import torch
import torch.nn.functional as F
from hydra.errors import InstantiationException
from kornia.geometry.conversions import axis_angle_to_quaternion

from mtlpose.data.dataset import DataInfo
from mtlpose.data.toy import TOY_KEYPOINTS
from mtlpose.geometry import Camera, quaternion_to_rotation_matrix, rotation_error
from mtlpose.tasks.pose import decode_translation, focal_loss, rot6d_to_matrix, speed_loss
from mtlpose.training.module import load_tasks


def make_task(**kw):
    (t,) = load_tasks(["pose"], {"pose": {"depth_offset_m": 0.0, **kw}})
    t.setup(DataInfo(18, TOY_KEYPOINTS, (64, 64), ("mask",)))
    return t


def test_value_rot6d_of_rotation_columns_is_identity_map():
    R = quaternion_to_rotation_matrix(axis_angle_to_quaternion(torch.randn(8, 3, dtype=torch.float64)))
    x = torch.cat([R[..., 0], R[..., 1]], -1) * 3.0  # any positive scale
    assert torch.allclose(rot6d_to_matrix(x), R, atol=1e-10)
    assert torch.allclose(torch.linalg.det(rot6d_to_matrix(torch.randn(8, 6))), torch.ones(8), atol=1e-5)


def test_value_decode_translation_backprojects_centre():
    K = torch.from_numpy(Camera(64, 64, 35.0).K).float()
    t = torch.tensor([0.4, -0.3, 7.0])
    uv = (K @ t)[:2] / t[2]
    centre = torch.tensor([28.0, 36.0])
    raw = torch.cat([(uv - centre) / 8.0, t[2:]])
    assert torch.allclose(decode_translation(raw, centre, torch.tensor(8.0), K, 0.0, 1.0), t, atol=1e-5)
    raw_off = torch.cat([(uv - centre) / 8.0, (t[2:] - 5.0) / 2.0])
    assert torch.allclose(decode_translation(raw_off, centre, torch.tensor(8.0), K, 5.0, 2.0), t, atol=1e-5)


def test_value_decode_translation_undoes_the_lens():
    """The centre a distorting lens images (cv2.projectPoints) decodes to the true translation."""
    import cv2
    import numpy as np

    K = np.array([[300.0, 0.0, 96.0], [0.0, 300.0, 60.0], [0.0, 0.0, 1.0]])
    dist = np.array([-0.224, 0.514, -0.00066, -0.00021, -0.131])  # SPEED+'s lens
    t = np.array([0.9, -0.5, 4.0])
    uv, _ = cv2.projectPoints(t[None], np.zeros(3), np.zeros(3), K, dist)
    centre = torch.tensor([[100.0, 40.0]], dtype=torch.float64)
    raw = torch.tensor([[*((uv[0, 0] - centre[0].numpy()) / 8.0), t[2]]], dtype=torch.float64)
    args = (raw, centre, torch.tensor([8.0], dtype=torch.float64), torch.from_numpy(K)[None], 0.0, 1.0)
    got = decode_translation(*args, torch.from_numpy(dist)[None])
    assert torch.allclose(got, torch.from_numpy(t)[None], atol=1e-6)
    assert not torch.allclose(decode_translation(*args), torch.from_numpy(t)[None], atol=1e-2)


def _rotations(n, seed):
    g = torch.Generator().manual_seed(seed)
    return quaternion_to_rotation_matrix(axis_angle_to_quaternion(torch.randn(n, 3, generator=g)))


def test_value_speed_loss_is_the_score_with_bounded_gradients():
    """The loss is the metric with the cosine clamped to 1 - 1e-6: the metric stays exact, while the
    loss's gradient stays bounded near an exact rotation, where arccos's slope 1/sin(angle) grows
    without bound (the reason for the eps of :func:`rotation_error`)."""
    R = quaternion_to_rotation_matrix(axis_angle_to_quaternion(torch.tensor([[0.0, 0.0, 0.3]])))
    t = torch.tensor([[0.0, 0.0, 5.0]])
    assert speed_loss(R, t, torch.eye(3)[None], t).item() == pytest.approx(0.3, abs=1e-5)
    angles = torch.logspace(-5, -1, 9, dtype=torch.float64)
    axes = torch.zeros(9, 3, dtype=torch.float64)
    axes[:, 2] = angles
    R_true = torch.eye(3, dtype=torch.float64).expand(9, 3, 3)
    t = torch.tensor([[0.0, 0.0, 5.0]], dtype=torch.float64).expand(9, 3)
    norms = {}
    for name, f in (("metric", rotation_error), ("loss", lambda R, Rt: speed_loss(R, t, Rt, t))):
        R_pred = quaternion_to_rotation_matrix(axis_angle_to_quaternion(axes)).requires_grad_(True)
        value = f(R_pred, R_true)
        value.sum().backward()
        norms[name] = R_pred.grad.flatten(1).norm(dim=1)
        if name == "metric":
            torch.testing.assert_close(value, angles)  # exact down to 1e-5 rad
    assert norms["metric"].max() > 5e4 and norms["loss"].max() < 1e3


def test_value_speed_loss_equals_the_former_formula():
    """``speed_loss`` (now :func:`mtlpose.geometry.speed_score` with eps) gives the values and
    gradients of the former hand-written loss (kept here as the reference)."""

    def former(R_pred, t_pred, R_true, t_true, eps=1e-6):
        tr = torch.einsum("...ij,...ij->...", R_pred, R_true)
        angle = torch.arccos(((tr - 1) / 2).clamp(-1 + eps, 1 - eps))
        return angle + (t_pred - t_true).norm(dim=-1) / t_true.norm(dim=-1).clamp(min=1e-6)

    g = torch.Generator().manual_seed(1)
    R_true = _rotations(32, 2)
    R_pred = torch.cat([_rotations(31, 3), R_true[:1]])  # one exact: the clamp
    t_true = torch.randn(32, 3, generator=g) + torch.tensor([0.0, 0.0, 8.0])
    t_pred = t_true + 0.3 * torch.randn(32, 3, generator=g)
    grads = []
    for f in (speed_loss, former):
        R, t = R_pred.clone().requires_grad_(True), t_pred.clone().requires_grad_(True)
        value = f(R, t, R_true, t_true)
        value.sum().backward()
        grads.append((value.detach(), R.grad, t.grad))
    for new, old in zip(*grads, strict=True):
        torch.testing.assert_close(new, old, rtol=1e-6, atol=1e-6)


def test_value_focal_hand_made():
    logits = torch.tensor([[0.0, 0.0, 0.0]])
    state = torch.tensor([[1, 0, -1]])
    # p = 0.5: positive 0.25 * 0.25 * ln2, negative 0.75 * 0.25 * ln2, ignored 0; one positive
    assert focal_loss(logits, state).item() == pytest.approx(0.25 * math.log(2))
    assert focal_loss(logits, torch.tensor([[0, 0, -1]])).item() == pytest.approx(
        2 * 0.75 * 0.25 * math.log(2)
    )


@pytest.mark.parametrize(("alpha", "gamma"), [(0.25, 2.0), (0.5, 1.0)])
def test_value_focal_loss_equals_the_former_formula(alpha, gamma):
    """``focal_loss`` (now torchvision's ``sigmoid_focal_loss``) gives the values and gradients of
    the former hand-written loss (kept here as the reference)."""

    def former(logits, state, alpha, gamma):
        target = (state == 1).to(logits.dtype)
        ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
        p = torch.sigmoid(logits)
        p_t = p * target + (1 - p) * (1 - target)
        a_t = alpha * target + (1 - alpha) * (1 - target)
        loss = a_t * (1 - p_t) ** gamma * ce * (state >= 0)
        return loss.sum() / target.sum().clamp(min=1.0)

    g = torch.Generator().manual_seed(0)
    logits = 4 * torch.randn(4, 200, generator=g)
    state = torch.randint(-1, 2, (4, 200), generator=g)
    results = []
    for f in (focal_loss, former):
        x = logits.clone().requires_grad_(True)
        value = f(x, state, alpha, gamma)
        value.backward()
        results.append((value.detach(), x.grad))
    for new, old in zip(*results, strict=True):
        torch.testing.assert_close(new, old, rtol=1e-6, atol=1e-7)


def test_value_loss_without_positives_is_finite():
    task = make_task(match_best=False)
    n = task.grid.boxes.shape[0]
    pred = {
        "anchor_logits": torch.zeros(1, n, requires_grad=True),
        "rot6d": torch.randn(1, n, 6),
        "trans": torch.randn(1, n, 3),
    }
    batch = {
        "box": torch.tensor([[30.0, 30, 31, 31]]),
        "K": torch.eye(3)[None],
        "q": torch.tensor([[1.0, 0, 0, 0]]),
        "t": torch.tensor([[0.0, 0, 5]]),
    }
    loss = task.loss(pred, batch)
    assert torch.isfinite(loss)
    loss.backward()


def test_value_decode_picks_best_anchor_and_loss_zero_at_truth():
    task = make_task(match_best=False, cls_weight=0.0)
    boxes, strides = task.grid.boxes, task.grid.strides
    n = boxes.shape[0]
    K = torch.from_numpy(Camera(64, 64, 35.0).K).float()
    q = axis_angle_to_quaternion(torch.tensor([[0.2, -0.5, 0.1]]))
    R = quaternion_to_rotation_matrix(q)[0]
    t = torch.tensor([0.2, 0.1, 6.0])
    centres = (boxes[:, :2] + boxes[:, 2:]) / 2
    uv = (K @ t)[:2] / t[2]
    rot6d = torch.cat([R[:, 0], R[:, 1]]).expand(1, n, 6).clone()
    trans = torch.cat([(uv - centres) / strides[:, None], torch.full((n, 1), 6.0)], -1)[None]
    logits = torch.full((1, n), -5.0)
    logits[0, 123] = 3.0
    pred = {"anchor_logits": logits, "rot6d": rot6d, "trans": trans}
    batch = {"box": boxes[123:124].clone(), "K": K[None], "q": q, "t": t[None]}
    assert task.loss(pred, batch).item() < 2e-3  # arccos(1 - 1e-6) = 1.4e-3: the clamp
    dec = task.decode(pred, batch)
    assert dec["anchor"].item() == 123
    assert torch.allclose(dec["t"][0], t, atol=1e-4) and torch.allclose(dec["R"][0], R, atol=1e-5)
    pred["rot6d"] = torch.randn(1, n, 6)
    assert task.loss(pred, batch).item() > 0.1


def test_error_anchor_count():
    with pytest.raises(InstantiationException, match="num_anchors"):
        make_task(num_anchors=3)


def test_value_pose_subnets_and_decoding_stay_fp32_under_bf16_autocast():
    """Under bf16 autocast (the paper profile's precision) the rotation and translation subnets and
    the decoding run in fp32: on fixed features the depth is within 1 mm of the fp32 network's, the
    rotation within 1e-5, while the class logits (left to autocast) are bf16."""
    torch.manual_seed(0)
    task = make_task(depth_offset_m=12.0)
    # batch statistics (an untrained head's running ones shrink its maps 250x): raw depths of
    # decimetres to metres, as a trained head's
    head = task.build_head(16, [4, 8, 16, 32, 64, 128]).train()
    feats = [torch.randn(2, 16, s, s) for s in (16, 8, 4, 2, 1, 1)]
    K = torch.from_numpy(Camera(64, 64, 35.0).K).float()
    batch = {"K": K.expand(2, 3, 3)}
    with torch.no_grad():
        ref = head(feats)
        want = task.decode(ref, batch)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            pred = head(feats)
            got = task.decode(pred, batch)
    assert ref["trans"][..., 2].abs().max() > 1  # bf16 would round such raw depths by mm to cm
    assert pred["anchor_logits"].dtype == torch.bfloat16
    assert pred["trans"].dtype == torch.float32 and got["t"].dtype == torch.float32
    assert (got["t"][:, 2] - want["t"][:, 2]).abs().max() < 1e-3
    assert (pred["trans"][..., 2] - ref["trans"][..., 2]).abs().max() < 1e-3
    assert (pred["rot6d"] - ref["rot6d"]).abs().max() < 1e-5
