"""The on-disk dataset format, read and written here only (renderer and trainer agree by construction).

Layout (SPEED+-compatible; the same reader loads the public SPEED+ ``synthetic/`` folder)::

    root/
      camera.json       cameraMatrix, distCoeffs, Nu, Nv (SPEED+ keys) + fov_deg, render_resolution
      keypoints.json    {"names": [...], "points_body_m": [[x, y, z], ...]}
      train.json  validation.json  test.json      lists of records
      images/<filename>
      masks/<stem>.png  (optional; our renders always have them)

Our renders add (``mtlpose-render``): ``images/img000000.png ...`` (:func:`image_name`),
``labels/<stem>.json`` (one record per image, written last: it marks the image done),
``render_settings.json`` (the settings that determine the content, and the ``exposure_summary`` of
the realistic look) and ``contact_sheet.png``.

A record has the SPEED+ keys ``filename``, ``q_vbs2tango_true`` (w, x, y, z) and
``r_Vo2To_vbs_true`` (m), meaning ``p_cam = R(q) p_body + r`` (see ``mtlpose.geometry``), plus our
extras ``keypoints_px`` (K x 2, continuous pixels at the written resolution), ``keypoints_visible``
(K booleans: inside the frame), ``bbox_xyxy`` (tight box of the mask, pixels) and ``mask`` (path
relative to root), then the render's own (:class:`RenderInfo`). SPEED+ records lack the extras; the
dataset then derives what a task needs.

SPEED+ keeps ``camera.json`` one level above ``synthetic/``; the reader looks there too. SPEED+ ships
no keypoints file: pass ``keypoints_path`` to :func:`read_keypoints`.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from mtlpose import runs
from mtlpose.geometry import Camera

SPLITS = ("train", "validation", "test")
IMAGES, MASKS, LABELS = "images", "masks", "labels"
"""The folders of a dataset."""
RENDER_SETTINGS = "render_settings.json"
EXPOSURE_SUMMARY = "exposure_summary"
"""The key of the settings file that holds the measured exposure (not a setting)."""
CONTACT_SHEET = "contact_sheet.png"


class DatasetError(ValueError):
    """A dataset file is missing or malformed; the message names the file and the record."""


@dataclass
class Record:
    """One labelled image. Units: metres, continuous pixels at the written resolution."""

    filename: str
    q_vbs2tango_true: list[float]
    r_Vo2To_vbs_true: list[float]
    keypoints_px: list[list[float]] | None = None
    keypoints_visible: list[bool] | None = None
    bbox_xyxy: list[float] | None = None
    mask: str | None = None
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if v is not None and k != "extra"}
        d.update(self.extra)
        return d


@dataclass
class RenderInfo:
    """The extras a render adds to a record, after the keys above (None: not written).

    Attributes:
        index: the image's index in the dataset.
        sequence, frame: trajectory mode: the sequence and the frame inside it.
        sensor: realistic look: the camera's draws (``seed``, ``gain``, ``defocus_px``, ``read_noise``).
        earth_in_view: realistic look: whether the Earth is in the frame.
        clipped_share, target_mean: realistic look: the share of the target's pixels at full scale
            and their mean 8-bit level (None when the target covers no pixel).
    """

    index: int
    sequence: int | None = None
    frame: int | None = None
    sensor: dict | None = None
    earth_in_view: bool | None = None
    clipped_share: float | None = None
    target_mean: float | None = None

    def to_json(self) -> dict:
        return {k: v for k, v in asdict(self).items() if v is not None}

    @classmethod
    def of(cls, rec: Record) -> RenderInfo:
        return cls(**{f.name: rec.extra.get(f.name) for f in fields(cls)})


@dataclass(frozen=True)
class CameraInfo:
    """Contents of ``camera.json``: the intrinsics at the written resolution plus provenance."""

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    fov_deg: float | None = None
    render_resolution: tuple[int, int] | None = None

    @classmethod
    def from_camera(cls, camera: Camera, render_resolution: tuple[int, int] | None = None) -> CameraInfo:
        return cls(camera.K, np.zeros(5), camera.width, camera.height, camera.fov_deg, render_resolution)


def atomic_write(path: Path, data: str | bytes) -> None:
    """Write text or bytes via a temp file + rename, so a reader (or a resumed render) never sees a
    half-written file."""
    if not isinstance(data, (str, bytes)):
        raise TypeError(f"atomic_write takes str or bytes, got {type(data).__name__}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w" if isinstance(data, str) else "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _read_json(path: Path):
    if not path.is_file():
        raise DatasetError(f"{path}: file not found")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e})") from e


def write_camera(root: Path, info: CameraInfo) -> None:
    K = np.asarray(info.K, dtype=float)
    d = {
        "Nu": info.width,
        "Nv": info.height,
        "fx": K[0, 0],
        "fy": K[1, 1],
        "ccx": K[0, 2],
        "ccy": K[1, 2],
        "cameraMatrix": K.tolist(),
        "distCoeffs": np.asarray(info.dist, dtype=float).tolist(),
        "pixel_convention": "continuous: pixel (j, i) covers [j, j+1) x [i, i+1)",
    }
    if info.fov_deg is not None:
        d["fov_deg"] = info.fov_deg
    if info.render_resolution is not None:
        d["render_resolution"] = list(info.render_resolution)
    atomic_write(Path(root) / "camera.json", json.dumps(d, indent=2))


def find_camera_file(root: Path) -> Path:
    root = Path(root)
    for p in (root / "camera.json", root.parent / "camera.json"):
        if p.is_file():
            return p
    raise DatasetError(f"{root / 'camera.json'}: file not found (also looked in {root.parent})")


def read_camera(root: Path) -> CameraInfo:
    path = find_camera_file(root)
    d = _read_json(path)
    try:
        K = np.asarray(d["cameraMatrix"], dtype=float)
        dist = np.asarray(d.get("distCoeffs", [0.0] * 5), dtype=float).ravel()
        width, height = int(d["Nu"]), int(d["Nv"])
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{path}: needs cameraMatrix (3x3), Nu and Nv ({e!r})") from e
    if K.shape != (3, 3):
        raise DatasetError(f"{path}: cameraMatrix has shape {K.shape}, expected (3, 3)")
    rr = d.get("render_resolution")
    return CameraInfo(K, dist, width, height, d.get("fov_deg"), tuple(rr) if rr else None)


def write_keypoints(root: Path, names: list[str], points_body_m: np.ndarray) -> None:
    pts = np.asarray(points_body_m, dtype=float)
    if pts.shape != (len(names), 3):
        raise ValueError(f"keypoints: {len(names)} names but points of shape {pts.shape}")
    d = {"names": list(names), "points_body_m": pts.tolist(), "frame": "Tango body frame (SPEED)"}
    atomic_write(Path(root) / "keypoints.json", json.dumps(d, indent=2))


def read_keypoints(root: Path, keypoints_path: Path | None = None) -> tuple[list[str], np.ndarray]:
    """Returns (names, (K, 3) body-frame points in metres)."""
    path = Path(keypoints_path) if keypoints_path else Path(root) / "keypoints.json"
    if not path.is_file():
        if keypoints_path:
            raise DatasetError(f"data.keypoints_path={path}: file not found")
        raise DatasetError(
            f"{path}: file not found. A dataset without keypoints.json (SPEED+ ships none) needs "
            f"data.keypoints_path=<file>; conf/data/tango_keypoints_11.json holds the 11 public Tango "
            f"keypoints (data=speedplus sets it)"
        )
    d = _read_json(path)
    try:
        names = list(d["names"])
        pts = np.asarray(d["points_body_m"], dtype=float)
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{path}: needs 'names' and 'points_body_m' ({e!r})") from e
    if pts.ndim != 2 or pts.shape != (len(names), 3):
        raise DatasetError(f"{path}: points_body_m has shape {pts.shape}, expected ({len(names)}, 3)")
    return names, pts


def split_path(root: Path, split: str) -> Path:
    return Path(root) / f"{split}.json"


def write_split(root: Path, split: str, records: list[Record]) -> None:
    atomic_write(split_path(root, split), json.dumps([r.to_json() for r in records], indent=1))


def _check_vec(path: Path, i: int, name: str, value, n: int) -> list[float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise DatasetError(f"{path}: record {i}: {name} must be {n} finite numbers, got {value!r}")
    return arr.tolist()


def _parse_record(path: Path, i: int, d: dict, num_keypoints: int | None) -> Record:
    if not isinstance(d, dict):
        raise DatasetError(f"{path}: record {i} is not an object")
    fname = d.get("filename")
    q_key = "q_vbs2tango_true" if "q_vbs2tango_true" in d else "q_vbs2tango"  # SPEED (2019) name
    r_key = "r_Vo2To_vbs_true" if "r_Vo2To_vbs_true" in d else "r_Vo2To_vbs"
    present = {"filename": bool(fname), "q_vbs2tango_true": q_key in d, "r_Vo2To_vbs_true": r_key in d}
    missing = [k for k, ok in present.items() if not ok]
    if missing:
        raise DatasetError(f"{path}: record {i} ({fname or 'no filename'}): missing {', '.join(missing)}")
    where = f"record {i} ({fname})"
    q = _check_vec(path, i, q_key, d[q_key], 4)
    if abs(math.sqrt(sum(c * c for c in q)) - 1.0) > 1e-3:
        raise DatasetError(f"{path}: {where}: {q_key} is not a unit quaternion: {q}")
    r = _check_vec(path, i, r_key, d[r_key], 3)
    rec = Record(filename=fname, q_vbs2tango_true=q, r_Vo2To_vbs_true=r)
    if "keypoints_px" in d:
        kp = np.asarray(d["keypoints_px"], dtype=float)
        k = num_keypoints if num_keypoints is not None else len(kp)
        if kp.shape != (k, 2):
            raise DatasetError(f"{path}: {where}: keypoints_px has shape {kp.shape}, expected ({k}, 2)")
        vis = d.get("keypoints_visible", [True] * k)
        if len(vis) != k:
            raise DatasetError(f"{path}: {where}: keypoints_visible has {len(vis)} entries, expected {k}")
        rec.keypoints_px, rec.keypoints_visible = kp.tolist(), [bool(v) for v in vis]
    if "bbox_xyxy" in d:
        rec.bbox_xyxy = _check_vec(path, i, "bbox_xyxy", d["bbox_xyxy"], 4)
    rec.mask = d.get("mask")
    known = {"filename", q_key, r_key, "keypoints_px", "keypoints_visible", "bbox_xyxy", "mask"}
    rec.extra = {k: v for k, v in d.items() if k not in known}
    return rec


def image_dir(root: Path) -> Path:
    return Path(root) / IMAGES


def image_name(index: int) -> str:
    """The file name of image ``index`` of our renders."""
    return f"img{index:06d}.png"


def mask_name(filename: str) -> str:
    """The mask of image ``filename``, relative to the root (a record's ``mask`` value)."""
    return f"{MASKS}/{Path(filename).stem}.png"


def mask_path(root: Path, rec: Record) -> Path | None:
    """The record's mask file: its ``mask`` key, else ``masks/<stem>.png`` if present (SPEED+)."""
    if rec.mask:
        return Path(root) / rec.mask
    p = Path(root) / mask_name(rec.filename)
    return p if p.is_file() else None


def label_path(root: Path, filename: str) -> Path:
    """The label file of image ``filename`` (our renders)."""
    return Path(root) / LABELS / f"{Path(filename).stem}.json"


def write_label(root: Path, rec: Record) -> None:
    atomic_write(label_path(root, rec.filename), json.dumps(rec.to_json()))


def read_label(root: Path, filename: str) -> Record:
    path = label_path(root, filename)
    return _parse_record(path, 0, _read_json(path), None)


def read_render_settings(root: Path) -> dict | None:
    """The settings file of a render without its exposure summary, or None where there is none."""
    path = Path(root) / RENDER_SETTINGS
    if not path.is_file():
        return None
    d = _read_json(path)
    d.pop(EXPOSURE_SUMMARY, None)
    return d


def write_render_settings(root: Path, settings: dict, summary: dict | None = None) -> None:
    d = settings if summary is None else {**settings, EXPOSURE_SUMMARY: summary}
    atomic_write(Path(root) / RENDER_SETTINGS, json.dumps(d, indent=2))


def read_split(
    root: Path, split: str, num_keypoints: int | None = None, check_files: bool = True
) -> list[Record]:
    """Read and validate ``<root>/<split>.json``.

    Raises:
        DatasetError: naming the file and the record when a file is missing, a record lacks a key or
            has a wrong shape, or (with ``check_files``) an image or mask file does not exist.
    """
    path = split_path(root, split)
    data = _read_json(path)
    if not isinstance(data, list):
        raise DatasetError(f"{path}: expected a list of records, got {type(data).__name__}")
    records = [_parse_record(path, i, d, num_keypoints) for i, d in enumerate(data)]
    if check_files:
        for i, rec in enumerate(records):
            img = image_dir(root) / rec.filename
            if not img.is_file():
                raise DatasetError(f"{path}: record {i}: image {img} not found")
            if rec.mask and not (Path(root) / rec.mask).is_file():
                raise DatasetError(f"{path}: record {i}: mask {Path(root) / rec.mask} not found")
    return records


def describe(root: Path) -> dict[str, str]:
    """What a dataset folder holds, for a run's parameters: its pose distribution and resolution.

    Read from ``render_settings.json`` (our renders); a folder without one (SPEED+) gives its name only.
    """
    root = Path(root)
    out = {"data/source": root.name}
    s = read_render_settings(root)
    if s is None:
        return out
    poses = s.get("poses", {})
    r = poses.get("range_m")
    spread = poses.get("attitude_spread_deg", 180)
    attitude = "all attitudes" if spread >= 180 else f"attitudes within {spread} deg of a nominal view"
    out[runs.PARAM_POSES] = (
        f"{poses.get('mode', 'random')} poses, {r[0]:g}-{r[1]:g} m, {attitude}" if r else "?"
    )
    out[runs.PARAM_IMAGES] = f"{s.get('num_images', '?')} at {s.get('write_resolution', '?')} px"
    return out


_fingerprints: dict[tuple, str] = {}  # (file, size, mtime) of every file hashed -> the fingerprint


def fingerprint(root: Path, extra: tuple[Path, ...] = ()) -> str:
    """The identity of a dataset's content for reuse: a hash of its JSON files (camera, keypoints,
    the split files that hold every image's labels, the render settings; the top folder and one
    level below, as SPEED+'s ``synthetic/``, ``lightbox/``) and of ``extra`` files (a keypoints file
    kept elsewhere). The per-image label files are left out (the split files repeat them). Hashed
    once per dataset and process: the result is kept while no file's size or time changes.
    Returns "" for a folder without a split file."""
    root = Path(root)
    files = sorted(
        {p for p in (*root.glob("*.json"), *root.glob("*/*.json")) if p.parent.name != LABELS}
        | {Path(p) for p in extra if Path(p).is_file()}
    )
    if not any(p.stem in SPLITS for p in files):
        return ""
    key = tuple((str(p), p.stat().st_size, p.stat().st_mtime_ns) for p in files)
    if key not in _fingerprints:
        h = hashlib.sha256()
        for p in files:
            h.update(str(p.relative_to(root) if p.is_relative_to(root) else p.name).encode())
            h.update(p.read_bytes())
        _fingerprints[key] = h.hexdigest()[:16]
    return _fingerprints[key]
