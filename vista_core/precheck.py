"""Completeness pre-check: gates an episode must pass before it is scored or replayed.

Every failure has a stable reason code (:class:`Reason`) and a human-readable detail that says
where and how much. The check never raises for bad data: a :class:`~vista_core.episode.LoadFailure`
(unreadable or incomplete file) becomes a failed result with its code.

Defaults (:class:`PrecheckConfig`) follow the best public gate set (a FastUMI fork): pose gaps up to
0.10 s are bridgeable (SLERP inside them is fine), gripper gaps up to 0.20 s, video frame gaps up to
0.03 s (relaxed to 1.5 frame periods for slower cameras), at least 10 samples, tracking state
respected. Gaps are checked once per clock: a camera or gripper sampled on the pose rows shares the
pose clock, so a dropped row is reported once, as ``pose_gap``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from vista_core.episode import NS_PER_S, ArmTrack, CameraStream, Episode, LoadFailure
from vista_core.rotations import quat_angle_between
from vista_core.settings import Settings, setting
from vista_core.stats import median
from vista_core.video import VideoError, VideoFrames


class Reason(str, Enum):
    """Stable pre-check reason codes."""

    UNREADABLE_FILE = "unreadable_file"
    MISSING_STREAM = "missing_stream"
    LENGTH_MISMATCH = "length_mismatch"
    NON_FINITE = "non_finite"
    TIMESTAMPS_NOT_MONOTONIC = "timestamps_not_monotonic"
    POSE_GAP = "pose_gap"
    GRIPPER_GAP = "gripper_gap"
    VIDEO_GAP = "video_gap"
    BAD_QUATERNION = "bad_quaternion"
    TOO_SHORT = "too_short"
    TRACKING_LOST = "tracking_lost"
    VIDEO_UNREADABLE = "video_unreadable"
    VIDEO_FRAME_COUNT = "video_frame_count"
    ARMS_NOT_OVERLAPPING = "arms_not_overlapping"


class PrecheckConfig(Settings):
    """Pre-check thresholds (seconds, metres, degrees)."""

    min_samples: int = setting(10, ge=2, description="fewest pose samples per arm")
    min_duration_s: float = setting(1.0, ge=0, description="shortest pose-clock span")
    max_pose_gap_s: float = setting(0.10, gt=0, description="largest pose sample interval")
    max_gripper_gap_s: float = setting(0.20, gt=0, description="largest gripper sample interval (own clock)")
    max_video_gap_s: float = setting(0.03, gt=0, description="largest video frame interval (own clock)")
    video_gap_periods: float = setting(1.5, gt=1, description="...or this many nominal frame periods, if larger")
    quat_norm_tol: float = setting(0.01, gt=0, description="allowed | |q| - 1 |")
    max_speed_m_s: float = setting(3.0, gt=0, description="faster TCP motion is a tracking jump")
    max_angular_speed_deg_s: float = setting(1000.0, gt=0, description="faster TCP rotation is a tracking jump")
    max_lost_run_s: float = setting(0.10, ge=0, description="longest run of tracking-lost samples")
    max_lost_fraction: float = setting(0.05, ge=0, le=1, description="largest share of tracking-lost samples")
    min_arm_overlap: float = setting(0.9, ge=0, le=1, description="left/right time overlap / union (dual arm)")
    require_gripper: bool = setting(True, description="a gripper stream per arm (where the format has one)")
    require_camera: bool = setting(True, description="a camera per arm (where the format has video)")
    decode_check: str = setting("first_last", pattern="^(none|first|first_last)$", description="frames decoded per camera")


@dataclass
class PrecheckResult:
    """Outcome for one episode. ``reasons`` are unique codes in order of first finding."""

    episode_id: str
    source: str
    format: str
    arms: list[str]
    n_samples: int
    duration_s: float
    passed: bool
    reasons: list[str] = field(default_factory=list)
    details: list[str] = field(default_factory=list)
    content_hash: str | None = None
    notes: list[str] = field(default_factory=list)  # what the reader repaired or trimmed (not failures)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class _Findings:
    def __init__(self) -> None:
        self.reasons: list[str] = []
        self.details: list[str] = []

    def add(self, code: Reason, detail: str) -> None:
        if code.value not in self.reasons:
            self.reasons.append(code.value)
        self.details.append(f"{code.value}: {detail}")


def _t(ns: int) -> str:
    return f"t={ns / NS_PER_S:.3f}s"


def _check_clock(f: _Findings, what: str, t_ns: np.ndarray, max_gap_s: float, gap_code: Reason) -> bool:
    """Strictly increasing and no interval above ``max_gap_s``; False when not monotonic."""
    if t_ns.size < 2:
        return True
    dt = np.diff(t_ns)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        i = int(bad[0])
        kind = "duplicate" if dt[i] == 0 else "decreasing"
        f.add(Reason.TIMESTAMPS_NOT_MONOTONIC,
              f"{what}: {bad.size} non-increasing step(s); first {kind} at sample {i + 1} ({_t(int(t_ns[i + 1]))})")
        return False
    i = int(np.argmax(dt))
    if dt[i] > max_gap_s * NS_PER_S:
        n_over = int(np.sum(dt > max_gap_s * NS_PER_S))
        f.add(gap_code, f"{what}: {dt[i] / NS_PER_S:.3f}s gap after {_t(int(t_ns[i]))} (limit {max_gap_s:.3f}s; {n_over} gap(s) over)")
    return True


def _first_bad(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _check_arm(f: _Findings, name: str, arm: ArmTrack, cfg: PrecheckConfig, carries_gripper: bool) -> None:
    n = arm.n_samples
    lengths = {"timestamps": n, "positions": arm.position.shape[0], "orientations": arm.quat_xyzw.shape[0]}
    if arm.tracking_ok is not None:
        lengths["tracking flags"] = arm.tracking_ok.shape[0]
    if len(set(lengths.values())) > 1:
        f.add(Reason.LENGTH_MISMATCH, f"{name} arm: " + ", ".join(f"{k} {v}" for k, v in lengths.items()))
    m = min(lengths.values())
    t, pos, quat = arm.t_ns[:m], arm.position[:m], arm.quat_xyzw[:m]
    ok = arm.tracking_ok[:m] if arm.tracking_ok is not None else np.ones(m, bool)

    finite = np.isfinite(pos).all(axis=1) & np.isfinite(quat).all(axis=1)
    bad_finite = ~finite & ok  # samples flagged lost are judged by the tracking gate alone
    if bad_finite.any():
        i = _first_bad(bad_finite)
        f.add(Reason.NON_FINITE, f"{name} arm: {int(bad_finite.sum())} pose sample(s) with NaN/Inf, first at sample {i} ({_t(int(t[i]))})")

    if n < cfg.min_samples:
        f.add(Reason.TOO_SHORT, f"{name} arm: {n} samples (minimum {cfg.min_samples})")
    elif m >= 2 and (int(t.max()) - int(t.min())) / NS_PER_S < cfg.min_duration_s:
        f.add(Reason.TOO_SHORT, f"{name} arm: {(int(t.max()) - int(t.min())) / NS_PER_S:.3f}s long (minimum {cfg.min_duration_s:.3f}s)")

    monotonic = _check_clock(f, f"{name} pose", t, cfg.max_pose_gap_s, Reason.POSE_GAP)

    usable = finite & ok
    norms = np.linalg.norm(np.where(usable[:, None], quat, 1.0), axis=1)
    bad_q = usable & (np.abs(norms - 1.0) > cfg.quat_norm_tol)
    if bad_q.any():
        i = _first_bad(bad_q)
        f.add(Reason.BAD_QUATERNION, f"{name} arm: {int(bad_q.sum())} quaternion(s) with |q| off 1 by > {cfg.quat_norm_tol}, "
                                     f"first |q|={norms[i]:.4f} at sample {i} ({_t(int(t[i]))})")

    _check_tracking(f, name, t, pos, quat, ok, usable, monotonic, cfg)
    _check_gripper(f, name, arm, cfg, carries_gripper)


def _check_tracking(f: _Findings, name: str, t: np.ndarray, pos: np.ndarray, quat: np.ndarray, ok: np.ndarray,
                    usable: np.ndarray, monotonic: bool, cfg: PrecheckConfig) -> None:
    m = t.shape[0]
    lost = ~ok
    if lost.any():
        frac = float(lost.mean())
        edges = np.diff(np.concatenate([[0], lost.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        # a run's length in time: from the last tracked sample before it to the first after it
        spans = [(int(t[min(e, m - 1)]) - int(t[max(s - 1, 0)])) / NS_PER_S for s, e in zip(starts, ends)]
        k = int(np.argmax(spans))
        if frac > cfg.max_lost_fraction or spans[k] > cfg.max_lost_run_s:
            f.add(Reason.TRACKING_LOST, f"{name} arm: tracking lost on {int(lost.sum())} sample(s) ({100 * frac:.1f}%), "
                                        f"longest run {spans[k]:.3f}s from {_t(int(t[starts[k]]))}")
            return
    if not monotonic or m < 2:
        return
    # jumps between consecutive usable samples that no hand can make
    idx = np.flatnonzero(usable)
    if idx.size < 2:
        return
    dt = np.diff(t[idx]) / NS_PER_S
    step = np.linalg.norm(np.diff(pos[idx], axis=0), axis=1)
    ang = np.degrees(quat_angle_between(quat[idx[:-1]] / np.linalg.norm(quat[idx[:-1]], axis=1, keepdims=True),
                                        quat[idx[1:]] / np.linalg.norm(quat[idx[1:]], axis=1, keepdims=True)))
    speed, ang_speed = step / dt, ang / dt
    if speed.max() > cfg.max_speed_m_s:
        i = int(np.argmax(speed))
        f.add(Reason.TRACKING_LOST, f"{name} arm: position jump of {step[i] * 1000:.0f} mm in {dt[i]:.3f}s "
                                    f"({speed[i]:.1f} m/s > {cfg.max_speed_m_s} m/s) at {_t(int(t[idx[i + 1]]))}")
    elif ang_speed.max() > cfg.max_angular_speed_deg_s:
        i = int(np.argmax(ang_speed))
        f.add(Reason.TRACKING_LOST, f"{name} arm: orientation jump of {ang[i]:.0f} deg in {dt[i]:.3f}s "
                                    f"({ang_speed[i]:.0f} deg/s > {cfg.max_angular_speed_deg_s:.0f}) at {_t(int(t[idx[i + 1]]))}")


def _check_gripper(f: _Findings, name: str, arm: ArmTrack, cfg: PrecheckConfig, carries_gripper: bool) -> None:
    if arm.gripper_width is None:
        if cfg.require_gripper and carries_gripper:
            f.add(Reason.MISSING_STREAM, f"{name} arm: no gripper width stream")
        return
    g, gt = arm.gripper_width, arm.gripper_t_ns
    if g.shape[0] < 2 and cfg.require_gripper:
        f.add(Reason.MISSING_STREAM, f"{name} arm: gripper stream has {g.shape[0]} sample(s)")
        return
    if g.shape[0] != gt.shape[0]:
        f.add(Reason.LENGTH_MISMATCH, f"{name} gripper: {g.shape[0]} widths for {gt.shape[0]} timestamps")
    k = min(g.shape[0], gt.shape[0])
    bad = ~np.isfinite(g[:k])
    if bad.any():
        i = _first_bad(bad)
        f.add(Reason.NON_FINITE, f"{name} gripper: {int(bad.sum())} NaN/Inf width(s), first at sample {i} ({_t(int(gt[i]))})")
    if not arm.gripper_shares_pose_clock:
        _check_clock(f, f"{name} gripper", gt[:k], cfg.max_gripper_gap_s, Reason.GRIPPER_GAP)


def _is_video(src) -> bool:
    """A video file behind ``src`` (through any index or window view)."""
    while not isinstance(src, VideoFrames) and hasattr(src, "base"):
        src = src.base
    return isinstance(src, VideoFrames)


def _check_camera(f: _Findings, key: str, cam: CameraStream, cfg: PrecheckConfig, pose_clocks: list[np.ndarray]) -> None:
    src = cam.frames
    is_video = _is_video(src)
    try:
        count = src.count()
    except Exception as exc:
        f.add(Reason.VIDEO_UNREADABLE, f"camera {key}: {src.describe()}: {exc}")
        return
    n_t = int(cam.t_ns.shape[0])
    if count != n_t:
        code = Reason.VIDEO_FRAME_COUNT if is_video else Reason.LENGTH_MISMATCH
        f.add(code, f"camera {key}: {count} frames stored, {n_t} frame timestamps")
    if cfg.decode_check != "none" and count > 0:
        probe = [0] if cfg.decode_check == "first" or count == 1 else [0, count - 1]
        try:
            frames = src.read(probe)
            if frames.ndim != 4 or frames.shape[-1] != 3 or frames.shape[0] != len(probe):
                raise VideoError(f"decoded shape {frames.shape}, expected (k, H, W, 3)")
        except Exception as exc:
            f.add(Reason.VIDEO_UNREADABLE, f"camera {key}: cannot decode frame(s) {probe} of {src.describe()}: {exc}")
    elif count == 0:
        f.add(Reason.VIDEO_UNREADABLE, f"camera {key}: {src.describe()} holds no frames")
    shared = any(c is cam.t_ns or np.array_equal(c, cam.t_ns) for c in pose_clocks)
    if not shared and n_t >= 2:
        period = median(np.diff(cam.t_ns)) / NS_PER_S
        limit = max(cfg.max_video_gap_s, cfg.video_gap_periods * period) if period > 0 else cfg.max_video_gap_s
        _check_clock(f, f"camera {key}", cam.t_ns, limit, Reason.VIDEO_GAP)


def precheck_episode(ep: Episode, config: PrecheckConfig | None = None) -> PrecheckResult:
    """Run every gate on one episode (never raises on bad data)."""
    cfg = config or PrecheckConfig()
    carries_gripper = "gripper" in ep.expects
    carries_video = "video" in ep.expects
    f = _Findings()
    if not ep.arms:
        f.add(Reason.MISSING_STREAM, "no arm pose stream")
    for name in ep.arm_names:
        _check_arm(f, name, ep.arms[name], cfg, carries_gripper)
    if cfg.require_camera and carries_video:
        named = any(k.startswith(a) for k in ep.cameras for a in ep.arm_names)
        for name in ep.arm_names if named else []:
            if not any(k.startswith(name) for k in ep.cameras):
                f.add(Reason.MISSING_STREAM, f"{name} arm: no wrist camera stream")
        if not ep.cameras:
            f.add(Reason.MISSING_STREAM, "no camera stream")
    clocks = [a.t_ns for a in ep.arms.values()]
    for key in sorted(ep.cameras):
        _check_camera(f, key, ep.cameras[key], cfg, clocks)
    if len(ep.arms) == 2:
        a, b = (ep.arms[n].t_ns for n in ep.arm_names)
        if a.size and b.size:
            inter = min(int(a.max()), int(b.max())) - max(int(a.min()), int(b.min()))
            union = max(int(a.max()), int(b.max())) - min(int(a.min()), int(b.min()))
            frac = max(inter, 0) / union if union > 0 else 1.0
            if frac < cfg.min_arm_overlap:
                f.add(Reason.ARMS_NOT_OVERLAPPING, f"left/right overlap {100 * frac:.0f}% of their span (minimum {100 * cfg.min_arm_overlap:.0f}%)")
    try:
        chash: str | None = ep.content_hash()
    except Exception:
        chash = None
    return PrecheckResult(
        episode_id=ep.episode_id, source=ep.source, format=ep.format, arms=ep.arm_names, n_samples=ep.n_samples,
        duration_s=round(ep.duration_s, 6), passed=not f.reasons, reasons=f.reasons, details=f.details, content_hash=chash,
        notes=[str(n) for n in ep.metadata.get("reader_notes", ())],
    )


def precheck_failure(fail: LoadFailure) -> PrecheckResult:
    """A load failure as a failed pre-check result."""
    code = Reason(fail.code)
    return PrecheckResult(
        episode_id=fail.episode_id, source=fail.source, format=fail.format, arms=[], n_samples=0, duration_s=0.0,
        passed=False, reasons=[code.value], details=[f"{code.value}: {fail.detail}"],
    )


def precheck(item: Episode | LoadFailure, config: PrecheckConfig | None = None) -> PrecheckResult:
    """Pre-check an Episode, or turn a LoadFailure into its failed result; any internal error is contained."""
    if isinstance(item, LoadFailure):
        return precheck_failure(item)
    try:
        return precheck_episode(item, config)
    except Exception as exc:  # noqa: BLE001 - a bug on odd data must not stop a batch
        return precheck_failure(LoadFailure(item.episode_id, item.source, item.format, Reason.UNREADABLE_FILE.value,
                                            f"pre-check could not evaluate the episode: {type(exc).__name__}: {exc}"))
