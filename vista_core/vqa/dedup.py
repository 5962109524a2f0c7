"""Near-duplicate frame removal within an episode.

Each frame gets a 64-bit perceptual hash (DCT hash: grey 32x32 area-resized image, the 8x8
lowest DCT frequencies without DC, each bit = coefficient above their median). Two frames of the
same episode are near-duplicates when the Hamming distance of their hashes is at most
``max_hamming`` (default 8 of 64 bits); near-duplicate groups are the connected components of
that relation. Of each group the sharpest frame (largest variance of the Laplacian of the grey
image) is kept; the others are removed with a reason:

- ``exact`` -- identical pixels to the kept frame,
- ``adjacent`` -- a neighbour in time (consecutive sampled frames of the same view) of a group member,
- ``same_episode`` -- otherwise (e.g. the scene looked the same at two distant moments).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from vista_core.vqa.sampling import SampledFrame

REASONS = ("exact", "adjacent", "same_episode")


def phash(image: NDArray[np.uint8]) -> int:
    """64-bit DCT perceptual hash of an RGB image."""
    grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    small = cv2.resize(grey, (32, 32), interpolation=cv2.INTER_AREA).astype(np.float32)
    coeffs = cv2.dct(small)[:8, :8].reshape(-1)[1:]  # drop DC: 63 coefficients
    bits = coeffs > np.median(coeffs)
    value = 0
    for b in bits:
        value = (value << 1) | int(b)
    return value << 1  # 64 bits, lowest bit unused


def hamming(a: int, b: int) -> int:
    return int(bin(a ^ b).count("1"))


def sharpness(image: NDArray[np.uint8]) -> float:
    """Variance of the Laplacian of the grey image (larger = sharper)."""
    grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    return float(cv2.Laplacian(grey, cv2.CV_64F).var())


@dataclass
class DedupReport:
    kept: list[SampledFrame] = field(default_factory=list)
    removed: list[tuple[SampledFrame, str, SampledFrame]] = field(default_factory=list)  # (frame, reason, kept twin)

    def counts(self) -> dict[str, int]:
        c = Counter(reason for _, reason, _ in self.removed)
        return {r: c.get(r, 0) for r in REASONS}


def dedup_frames(frames: list[SampledFrame], max_hamming: int = 8) -> DedupReport:
    """Remove near-duplicates among ``frames`` of one or more episodes (compared within an episode)."""
    report = DedupReport()
    by_episode: dict[str, list[int]] = {}
    for i, f in enumerate(frames):
        by_episode.setdefault(f.episode_id, []).append(i)
    hashes = [phash(f.image) for f in frames]
    sharp = [sharpness(f.image) for f in frames]
    for f, h, s in zip(frames, hashes, sharp):
        f.extra["phash"] = f"{h:016x}"
        f.extra["sharpness"] = s
    for members in by_episode.values():
        parent = {i: i for i in members}

        def find(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for a_pos, a in enumerate(members):
            for b in members[a_pos + 1:]:
                if hamming(hashes[a], hashes[b]) <= max_hamming:
                    parent[find(a)] = find(b)
        groups: dict[int, list[int]] = {}
        for i in members:
            groups.setdefault(find(i), []).append(i)
        # neighbours in time: consecutive sampled frames of one view
        adjacent: set[tuple[int, int]] = set()
        by_view: dict[str, list[int]] = {}
        for i in members:
            by_view.setdefault(frames[i].view, []).append(i)
        for idx in by_view.values():
            idx.sort(key=lambda i: frames[i].frame_index)
            adjacent |= {(a, b) for a, b in zip(idx, idx[1:])} | {(b, a) for a, b in zip(idx, idx[1:])}
        for group in groups.values():
            best = max(group, key=lambda i: (sharp[i], -frames[i].frame_index))
            report.kept.append(frames[best])
            for i in group:
                if i == best:
                    continue
                if np.array_equal(frames[i].image, frames[best].image):
                    reason = "exact"
                elif any((i, j) in adjacent for j in group if j != i):
                    reason = "adjacent"
                else:
                    reason = "same_episode"
                report.removed.append((frames[i], reason, frames[best]))
    order = {id(f): k for k, f in enumerate(frames)}
    report.kept.sort(key=lambda f: order[id(f)])
    return report
