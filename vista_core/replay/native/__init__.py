"""The replay's tick loop compiled: ``tickloop.c`` built once per machine and loaded with ctypes.

The Python modules (:mod:`~vista_core.replay.ik`, :mod:`~vista_core.replay.sim`,
:mod:`~vista_core.replay.collisions`) stay the reference: the C code follows them operation by
operation (same QPs through daqp's own C entry point, same MuJoCo calls, same distance skipping), so
scores agree to rounding (``tests/test_native_replay.py`` holds them within 1e-6 points). What
changes is the cost of a tick: no interpreter between the MuJoCo and daqp calls.

The library is compiled with the system's C compiler against the MuJoCo wheel's own headers and
``libmujoco`` into ``$VISTA_NATIVE_DIR`` (default ``~/.cache/vista/native``), named by a hash of the
source, the MuJoCo and daqp versions, the platform and the flags, so an upgrade rebuilds it and
concurrent workers never see a half-written file. Without a compiler, with a daqp other than 0.11
(whose structs ``tickloop.c`` declares), or with ``VISTA_NATIVE=0``, the Python loop runs instead.
``python -m vista_core.replay.native`` builds it ahead of time (``scripts/setup-env`` does).
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shutil
import subprocess
import weakref
from pathlib import Path
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from vista_core import atomic
from vista_core.replay.collisions import PairDistances

if TYPE_CHECKING:  # pragma: no cover
    from vista_core.replay.sim import JointServoSim

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("tickloop.c")
ABI = 3  # tickloop.c's vista_abi(): the struct layouts below
DAQP_SERIES = "0.11"  # tickloop.c declares daqp 0.11's DAQPProblem / DAQPResult; another release: the Python loop
FLAGS = ("-O2", "-fPIC", "-shared", "-std=gnu11", "-ffp-contract=off", "-fno-fast-math")

_P = ctypes.c_void_p
_D = ctypes.POINTER(ctypes.c_double)
_I = ctypes.POINTER(ctypes.c_int)


class _IKSpec(ctypes.Structure):
    _fields_ = [("m", _P), ("d", _P), ("n", ctypes.c_int), ("n_arms", ctypes.c_int), ("avoidance", ctypes.c_int),
                ("dofs", _I), ("sites", _I)] + [(f, _D) for f in ("lo", "hi", "lo_lim", "hi_lim", "budget", "wq", "edge", "home", "cost")] + [
                (f, ctypes.c_double) for f in ("damping", "posture_gain", "limit_cost", "clearance_m", "clearance_cost", "dmin",
                                               "detect", "tol_pos", "tol_rot")] + [("pd", _P)]


class _ServoSim(ctypes.Structure):
    _fields_ = [("m", _P), ("d", _P), ("nu", ctypes.c_int), ("substeps", ctypes.c_int), ("act_qpos", _I), ("ff", _D),
                ("tick_s", ctypes.c_double), ("q_target", _D)]


def enabled() -> bool:
    """Whether the compiled loop is wanted (``VISTA_NATIVE=0`` turns it off)."""
    return os.environ.get("VISTA_NATIVE", "1") != "0"


def build_dir() -> Path:
    if os.environ.get("VISTA_NATIVE_DIR"):
        return Path(os.environ["VISTA_NATIVE_DIR"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "vista" / "native"


def _mujoco_paths() -> tuple[Path, Path]:
    folder = Path(mujoco.__file__).parent
    return folder / "include", folder / f"libmujoco.so.{mujoco.__version__}"


def _daqp_version() -> str:
    from importlib.metadata import version

    return version("daqp")


def library_path() -> Path:
    """Where this source, MuJoCo / daqp version, platform and flag set's library lives (built or not)."""
    import platform

    h = hashlib.sha256(SOURCE.read_bytes())
    h.update(f"{mujoco.__version__}|{_daqp_version()}|{platform.machine()}|{platform.libc_ver()}|{' '.join(FLAGS)}|{ABI}".encode())
    return build_dir() / f"tickloop-{h.hexdigest()[:16]}.so"


def build(force: bool = False) -> Path:
    """Compile the library if it is not there yet (atomically: a temporary file renamed into place)."""
    out = library_path()
    if out.exists() and not force:
        return out
    wanted = os.environ.get("CC")
    cc = shutil.which(wanted) if wanted else (shutil.which("cc") or shutil.which("gcc"))
    include, libmujoco = _mujoco_paths()
    if cc is None:
        raise RuntimeError(f"no C compiler ({wanted!r} from CC)" if wanted else "no C compiler (cc/gcc) on PATH")
    if not (include / "mujoco" / "mujoco.h").exists() or not libmujoco.exists():
        raise RuntimeError(f"the MuJoCo wheel has no headers or library at {include.parent}")
    with atomic.replacing(out) as tmp:  # a loader sees the old library or the new one
        cmd = [cc, *FLAGS, "-I", str(include), str(SOURCE), "-o", str(tmp), str(libmujoco),
               f"-Wl,-rpath,{libmujoco.parent}", "-lm"]
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        except (OSError, subprocess.TimeoutExpired) as e:
            raise RuntimeError(f"running the C compiler {cc} failed: {e}") from None
        if p.returncode != 0:
            raise RuntimeError(f"compiling {SOURCE.name} failed: {p.stderr.strip()[:2000]}")
        os.chmod(tmp, 0o755)
    return out


_lib: ctypes.CDLL | None = None
_tried = False


def library() -> ctypes.CDLL | None:
    """The loaded library, building it on first use; None where it cannot be had (then the Python
    loop runs: the reason is logged once at INFO)."""
    global _lib, _tried
    if not enabled():  # (asked again each time: the setting may change within a process)
        return None
    if _lib is not None or _tried:
        return _lib
    _tried = True
    try:
        if not _daqp_version().startswith(DAQP_SERIES + "."):
            raise RuntimeError(f"daqp {_daqp_version()} installed; the compiled loop is written for daqp {DAQP_SERIES}")
        path = build()
        try:
            lib = ctypes.CDLL(str(path))
        except OSError as e:  # there but not loadable (another user's, a damaged file): build it afresh once
            log.warning("the compiled replay loop %s does not load (%s); rebuilding it", path, e)
            lib = ctypes.CDLL(str(build(force=True)))
        if lib.vista_abi() != ABI:
            raise RuntimeError(f"library ABI {lib.vista_abi()} != {ABI}")
        import daqp

        qp = ctypes.cast(ctypes.CDLL(daqp.__file__).daqp_quadprog, ctypes.c_void_p).value
        lib.vista_set_quadprog.argtypes = [ctypes.c_void_p]
        lib.vista_set_quadprog(qp)
        lib.vista_pd_new.restype = _P
        lib.vista_pd_new.argtypes = [ctypes.c_int, _I, ctypes.c_int, _I, _I, _I, _D, ctypes.c_double, ctypes.c_double]
        lib.vista_pd_free.argtypes = [_P]
        lib.vista_pd_set_exhaustive.argtypes = [_P, ctypes.c_int]
        lib.vista_pd_resolved.argtypes = [_P]
        lib.vista_pd_resolved.restype = ctypes.c_long
        lib.vista_ik_new.restype = _P
        lib.vista_ik_new.argtypes = [ctypes.POINTER(_IKSpec)]
        lib.vista_ik_free.argtypes = [_P]
        lib.vista_ik_active.argtypes = [_P]
        lib.vista_ik_solve.argtypes = [_P, _D, ctypes.c_char_p, _D, ctypes.c_int, _D, _I, _D]
        lib.vista_run_ticks.argtypes = [_P, ctypes.POINTER(_ServoSim), _P, ctypes.c_int, _D, ctypes.c_int, _I, _D, ctypes.c_int,
                                        _D, _D, _D, _D, _I, ctypes.c_char_p, _D, _D]
        _lib = lib
    except (OSError, RuntimeError, AttributeError, ImportError) as e:  # no compiler, no headers, an unwritable cache
        log.info("compiled replay loop unavailable (%s); using the Python loop", e)
    return _lib


def _d(a: np.ndarray) -> Any:
    return a.ctypes.data_as(_D)


def _i(a: np.ndarray) -> Any:
    return a.ctypes.data_as(_I)


class NativePairs:
    """A C twin of a :class:`~vista_core.replay.collisions.PairDistances` (same pairs, reach and
    cap; fresh state)."""

    def __init__(self, lib: ctypes.CDLL, pd: PairDistances):
        self.lib = lib
        pairs = np.ascontiguousarray(pd.pairs, dtype=np.intc)
        geoms = np.ascontiguousarray(pd.geoms, dtype=np.intc)
        ia, ib = np.ascontiguousarray(pd.ia, dtype=np.intc), np.ascontiguousarray(pd.ib, dtype=np.intc)
        r_rot = np.ascontiguousarray(pd._r_rot, dtype=float)
        self.ptr = lib.vista_pd_new(len(pairs), _i(pairs), len(geoms), _i(geoms), _i(ia), _i(ib), _d(r_rot), pd.reach, pd.cap)
        weakref.finalize(self, lib.vista_pd_free, self.ptr)

    def set_exhaustive(self, on: bool) -> None:
        self.lib.vista_pd_set_exhaustive(self.ptr, int(bool(on)))

    @property
    def resolved(self) -> int:
        return int(self.lib.vista_pd_resolved(self.ptr))


class NativeIK:
    """The C twin of a :class:`~vista_core.replay.ik.TickIK`: the same model, data (its qpos is the
    configuration), variables, bounds, weights and tasks."""

    def __init__(self, lib: ctypes.CDLL, ik: Any):  # a vista_core.replay.ik.TickIK, which imports this module
        self.lib = lib  # (no reference back to ``ik``: it holds this twin, and a cycle would wait for the collector)
        self._data = ik.config.data  # the C side writes this data's qpos: it must live as long as this twin
        m, p = ik.emb.model, ik.p
        self._model = m
        self.pairs = NativePairs(lib, ik._dist) if ik._dist is not None else None
        tasks = list(ik.tasks.values())
        self._keep = keep = {
            "dofs": np.ascontiguousarray(ik.dofs, dtype=np.intc),
            "sites": np.array([t.site for t in tasks], dtype=np.intc),
            **{k: np.ascontiguousarray(v, dtype=float) for k, v in (
                ("lo", ik.lo), ("hi", ik.hi), ("lo_lim", ik._lo_lim), ("hi_lim", ik._hi_lim), ("budget", ik.budget),
                ("wq", ik._wq), ("edge", ik._edge), ("home", ik._home_dofs), ("cost", tasks[0].cost if tasks else np.zeros(6)))}}
        spec = _IKSpec(m._address, ik.config.data._address, len(ik.dofs), len(tasks), int(p.collision_avoidance),
                       _i(keep["dofs"]), _i(keep["sites"]), *(_d(keep[k]) for k in ("lo", "hi", "lo_lim", "hi_lim", "budget", "wq", "edge", "home", "cost")),
                       p.damping, p.posture_gain, p.limit_cost, p.clearance_m, p.clearance_cost, p.collision_min_distance_m,
                       p.collision_detection_m, p.tol_pos_m, p.tol_rot_rad, self.pairs.ptr if self.pairs else None)
        if len(tasks) > 4 or any((t.cost != tasks[0].cost).any() for t in tasks):
            raise ValueError("the compiled IK takes up to 4 arms with one set of task costs")
        self.ptr = lib.vista_ik_new(ctypes.byref(spec))
        weakref.finalize(self, lib.vista_ik_free, self.ptr)
        self.arms = list(ik.tasks)
        self._targets = np.zeros((len(tasks), 7))
        self._errs = np.zeros((len(tasks), 2))
        self._conv = ctypes.c_int(0)

    def _sync(self) -> None:
        if self.pairs is not None:
            self.pairs.set_exhaustive(PairDistances.exhaustive)

    def solve(self, targets: dict[str, tuple[np.ndarray, np.ndarray]], q_start: np.ndarray,
              max_iters: int) -> tuple[np.ndarray, int, bool, dict[str, float], dict[str, float]]:
        """(q, iterations, converged, position errors m, rotation errors rad) as TickIK.solve."""
        self._sync()
        given = bytearray(len(self.arms))
        for i, a in enumerate(self.arms):
            if a in targets:
                pos, quat = targets[a]
                self._targets[i, :3], self._targets[i, 3:] = pos, quat
                given[i] = 1
        q0 = np.ascontiguousarray(q_start, dtype=float)
        q = np.empty_like(q0)
        it = self.lib.vista_ik_solve(self.ptr, _d(self._targets), bytes(given), _d(q0), int(max_iters), _d(q),
                                     ctypes.byref(self._conv), _d(self._errs))
        pos = {a: float(self._errs[i, 0]) for i, a in enumerate(self.arms) if a in targets}
        rot = {a: float(self._errs[i, 1]) for i, a in enumerate(self.arms) if a in targets}
        return q, int(it), bool(self._conv.value), pos, rot

    def collision_active(self) -> bool:
        return bool(self.lib.vista_ik_active(self.ptr))


def run_ticks(ik: NativeIK, sim: "JointServoSim", monitor_pairs: PairDistances, targets: np.ndarray,
              finger_adr: np.ndarray, finger_val: np.ndarray, max_iters: int, q_cmds: np.ndarray,
              keep_history: bool) -> dict[str, Any]:
    """``score_episode``'s tick loop in C. ``targets`` (T, arms, 7: pos m, quat wxyz, world) in the
    IK's arm order; ``finger_adr`` (F,) qpos addresses and ``finger_val`` (T, F) their targets;
    ``q_cmds`` (T + 1, nq), row 0 the settled start (the simulation's state), filled in place.
    Returns the reached site poses, the monitor's minima, the IK's convergence, the qpos history
    and the (ik, physics, collision) seconds."""
    lib = ik.lib
    T, A = targets.shape[:2]
    m = sim.model
    nq = m.nq
    mon = NativePairs(lib, monitor_pairs)
    mon.set_exhaustive(PairDistances.exhaustive)
    ik._sync()
    act = np.ascontiguousarray(sim.act_qpos, dtype=np.intc)
    ff = np.ascontiguousarray(sim.ff, dtype=float)
    q_target = np.ascontiguousarray(sim.q_target, dtype=float).copy()
    spec = _ServoSim(m._address, sim.data._address, m.nu, sim.substeps, _i(act), _d(ff), sim.tick_s, _d(q_target))
    tg = np.ascontiguousarray(targets, dtype=float)
    fa = np.ascontiguousarray(finger_adr, dtype=np.intc)
    fv = np.ascontiguousarray(finger_val, dtype=float).reshape(T, len(fa))
    assert q_cmds.flags.c_contiguous and q_cmds.shape == (T + 1, nq) and q_cmds.dtype == float
    out = {"site_pos": np.zeros((T, A, 3)), "site_mat": np.zeros((T, A, 9)), "min_dist": np.zeros(T),
           "pair_idx": np.zeros(T, dtype=np.intc), "qpos": np.zeros((T, nq)) if keep_history else None}
    ok = ctypes.create_string_buffer(max(T, 1))
    timing = np.zeros(3)
    lib.vista_run_ticks(ik.ptr, ctypes.byref(spec), mon.ptr, T, _d(tg), len(fa), _i(fa), _d(fv), int(max_iters), _d(q_cmds),
                        _d(out["site_pos"]), _d(out["site_mat"]), _d(out["min_dist"]), _i(out["pair_idx"]), ok,
                        _d(out["qpos"]) if keep_history else None, _d(timing))
    sim.q_target = q_cmds[T].copy()
    out["ik_ok"] = np.frombuffer(ok.raw[:T], dtype=np.uint8).astype(bool)
    out["timing"] = {"ik": float(timing[0]), "physics": float(timing[1]), "collision": float(timing[2])}
    out["monitor_resolved"] = mon.resolved
    return out
