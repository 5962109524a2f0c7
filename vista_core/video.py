"""Video files: lazy frame access and writing, through PyAV (FFmpeg).

Frames are ``uint8`` RGB ``(H, W, 3)``. A :class:`VideoFrames` may cover a time window of a
file (LeRobot v3 concatenates many episodes into one mp4): frames whose presentation time lies in
``[start_s, stop_s)`` belong to it.
"""

from __future__ import annotations

from contextlib import contextmanager
from fractions import Fraction
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
from numpy.typing import NDArray


class VideoError(RuntimeError):
    """A video file that cannot be opened or decoded."""


@contextmanager
def _opened(path: Path, what: str):
    """An open container whose FFmpeg errors surface as :class:`VideoError` ("cannot <what> ...")."""
    container = _open(path)
    try:
        yield container
    except VideoError:
        raise
    except Exception as exc:
        raise VideoError(f"cannot {what} video {path}: {exc}") from exc
    finally:
        container.close()


def _open(path: Path):
    import av

    try:
        container = av.open(str(path), mode="r")
    except Exception as exc:  # av raises many FFmpeg-derived types
        raise VideoError(f"cannot open video {path}: {exc}") from exc
    if not container.streams.video:
        container.close()
        raise VideoError(f"no video stream in {path}")
    return container


class VideoFrames:
    """Frames of a video file, optionally restricted to ``[start_s, stop_s)`` (seconds, pts)."""

    def __init__(self, path: str | Path, start_s: float | None = None, stop_s: float | None = None):
        self.path = Path(path)
        self.start_s = start_s
        self.stop_s = stop_s
        # half a frame of slack on the window edges absorbs float rounding of timestamps
        self._eps = 1e-4

    def _in_window(self, t: float) -> bool:
        if self.start_s is not None and t < self.start_s - self._eps:
            return False
        if self.stop_s is not None and t >= self.stop_s - self._eps:
            return False
        return True

    def _frame_time(self, pts: int | None, time_base: Fraction) -> float:
        return float((pts or 0) * time_base)

    def count(self) -> int:
        """Frames in the window, counted from the demuxed packets (no decoding)."""
        with _opened(self.path, "demux") as container:
            stream = container.streams.video[0]
            n = 0
            for packet in container.demux(stream):
                if packet.size == 0 or packet.pts is None:
                    continue
                if self._in_window(self._frame_time(packet.pts, stream.time_base)):
                    n += 1
            return n

    def iter_frames(self) -> Iterable[NDArray[np.uint8]]:
        """Decode every frame in the window, in presentation order."""
        with _opened(self.path, "decode") as container:
            stream = container.streams.video[0]
            # single-threaded on purpose: FFmpeg frame threads + a Python log callback (which
            # lerobot installs via av.logging) deadlock when the codec context is freed
            if self.start_s:
                container.seek(int(self.start_s / stream.time_base), stream=stream, backward=True, any_frame=False)
            for frame in container.decode(stream):
                t = self._frame_time(frame.pts, stream.time_base)
                if self.stop_s is not None and t >= self.stop_s - self._eps:
                    break
                if self._in_window(t):
                    yield frame.to_ndarray(format="rgb24")

    def read(self, indices: Sequence[int]) -> NDArray[np.uint8]:
        """Decode the frames at ``indices`` in one forward pass (stops after the largest index)."""
        wanted = sorted({int(i) for i in indices})
        if not wanted:
            return np.zeros((0, 0, 0, 3), np.uint8)
        if wanted[0] < 0:
            raise IndexError(f"negative frame index {wanted[0]} in {self.path}")
        got: dict[int, NDArray[np.uint8]] = {}
        last = wanted[-1]
        want = set(wanted)
        for i, frame in enumerate(self.iter_frames()):
            if i in want:
                got[i] = frame
            if i >= last:
                break
        missing = [i for i in wanted if i not in got]
        if missing:
            raise IndexError(f"frame {missing[0]} beyond the end of {self.path} ({len(got)} decoded)")
        return np.stack([got[int(i)] for i in indices])

    def describe(self) -> str:
        if self.start_s is None and self.stop_s is None:
            return str(self.path)
        return f"{self.path}[{self.start_s}s, {self.stop_s}s)"


def _pick_codec() -> str:
    import av

    for name in ("libx264", "h264", "mpeg4"):
        try:
            av.codec.Codec(name, "w")
            return name
        except Exception:
            continue
    raise VideoError("no usable video encoder (libx264/h264/mpeg4) in this PyAV build")


def write_video(path: str | Path, frames: Iterable[NDArray[np.uint8]], fps: float, *, codec: str | None = None) -> int:
    """Encode RGB frames to ``path`` at a constant ``fps``; returns the number of frames written.

    Frame ``k`` gets presentation time ``k / fps`` s (time base ``1/(fps*1000)`` keeps
    non-integer rates such as 59.94 Hz exact to the microsecond).
    """
    import av

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    codec = codec or _pick_codec()
    rate = Fraction(fps).limit_denominator(1001)
    n = 0
    with av.open(str(path), mode="w") as container:
        stream = None
        for frame in frames:
            frame = np.ascontiguousarray(frame, dtype=np.uint8)
            if stream is None:
                h, w = frame.shape[:2]
                stream = container.add_stream(codec, rate=rate)
                stream.width = w + (w % 2)
                stream.height = h + (h % 2)
                stream.pix_fmt = "yuv420p"
                stream.time_base = Fraction(1, int(round(float(rate) * 1000)))
                if codec in ("libx264", "h264"):
                    # x264's own log option: PyAV's Python log callback must stay off (it deadlocks
                    # threaded decoding when a codec context is freed)
                    stream.options = {"crf": "18", "preset": "veryfast", "g": "30", "x264-params": "log=-1"}
                else:
                    stream.bit_rate = 4_000_000
            if frame.shape[0] % 2 or frame.shape[1] % 2:
                frame = np.pad(frame, ((0, frame.shape[0] % 2), (0, frame.shape[1] % 2), (0, 0)), mode="edge")
            vf = av.VideoFrame.from_ndarray(frame, format="rgb24")
            vf.pts = int(round(n / float(rate) / stream.time_base))
            for packet in stream.encode(vf):
                container.mux(packet)
            n += 1
        if stream is not None:
            for packet in stream.encode():
                container.mux(packet)
    return n
