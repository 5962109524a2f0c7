"""Episode references: what to read, without reading it.

An :class:`EpisodeRef` (container path + format + episode id) is small and serialisable, so
batches of them travel to remote workers. :func:`list_refs` lists every episode under a source
cheaply -- a container's episode ids come from its index alone (a UMI zarr's ``episode_ends``, a
LeRobot dataset's episode metadata; one id for single-episode files), no arrays are loaded --
and :func:`load_refs` reads each container once for a batch, yielding every wanted episode (or
its :class:`~vista_core.episode.LoadFailure`).

A source or container may be an ``s3://`` URI: listing then runs on a light mirror and reading on
a staged copy (:mod:`vista_core.formats.staging`); refs, episode ids and ``Episode.source`` name
the object store, so workers anywhere can read them.

A container whose index cannot be read is listed with its own id; reading it then yields the
failure under that id, so nothing is silently dropped.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable, Iterator

from vista_core import objectstore
from vista_core.episode import Episode, LoadFailure
from vista_core.formats import FORMATS, discover, episode_id_for, staging
from vista_core.formats.base import FS_BYTES, ReadOptions, guarded, path_of, source_of, special_file_problem


@dataclass(frozen=True)
class EpisodeRef:
    container: str
    format: str
    episode_id: str


def list_refs(source: str | Path, format: str | None = None, options: ReadOptions | None = None) -> list[EpisodeRef]:
    """Every episode under ``source`` (unreadable containers included: their failure is a ref too)."""
    return list(iter_refs(source, format, options))


def iter_refs(source: str | Path, format: str | None = None, options: ReadOptions | None = None) -> Iterator[EpisodeRef]:
    remote = str(source) if objectstore.is_remote(source) else None
    if remote:
        source, base = staging.listing_mirror(remote)
        single = source.is_file()  # known from the mirror: no request per container
    else:
        source = Path(source)
        base = source if source.is_dir() else source.parent
    opts = options or ReadOptions()
    for path, fmt in discover(source, format):
        eid = episode_id_for(path, base)
        container = staging.remote_container(path, base, remote, single) if remote else source_of(path)
        spec = FORMATS[fmt]
        try:
            ids = list(spec.list_ids(path, eid, opts)) if spec.list_ids and not special_file_problem(path) else [eid]
        except Exception:  # noqa: BLE001 - the read will say what is wrong, under the container's id
            ids = [eid]
        for i in ids or [eid]:
            yield EpisodeRef(container, fmt, i)


def load_refs(refs: Iterable[EpisodeRef], options: ReadOptions | None = None, *,
              keep_staged: bool = False) -> Iterator[tuple[EpisodeRef, Episode | LoadFailure]]:
    """Yield (ref, Episode | LoadFailure), opening each container once; a wanted episode the
    container no longer holds is a failure, and a container-level failure (listed under the
    container's id) answers every ref of that container.

    A remote container is staged before it is read and, unless ``keep_staged`` (a consumer that
    keeps episodes -- and their video -- past the next one, like export), removed once the
    consumer asks for the next container's episodes."""
    by_container: dict[tuple[str, str], list[EpisodeRef]] = defaultdict(list)
    for r in refs:
        by_container[(r.container, r.format)].append(r)
    for (container, fmt), group in by_container.items():
        wanted = {r.episode_id: r for r in group}
        first = group[0].episode_id.split("#")[0]
        whole: LoadFailure | None = None
        remote = objectstore.is_remote(container)
        try:
            path = staging.stage(container, fmt) if remote else path_of(container)
        except (OSError, objectstore.ObjectStoreError) as exc:
            path, whole = None, LoadFailure(first, container, fmt, "unreadable_file", f"cannot fetch: {exc}")
        items = guarded(fmt, path, first, FORMATS[fmt].read(path, first, options or ReadOptions())) if path else ()
        for item in items:
            if remote or container.startswith(FS_BYTES):  # provenance: the object store, not this machine's staged
                if isinstance(item, LoadFailure):          # copy; a name that is not UTF-8: its reversible form
                    item = replace(item, source=container)
                else:
                    item.source = container
            ref = wanted.pop(item.episode_id, None)
            if ref is not None:
                yield ref, item
            elif isinstance(item, LoadFailure) and item.episode_id == first:
                whole = item
        for ref in wanted.values():
            if whole is not None:  # the container itself failed: every listed episode fails with its reason
                yield ref, LoadFailure(ref.episode_id, container, fmt, whole.code, whole.detail)
            else:  # vanished since it was listed
                yield ref, LoadFailure(ref.episode_id, container, fmt, "unreadable_file", "episode no longer in its container")
        if remote and not keep_staged:
            staging.unstage(container)
