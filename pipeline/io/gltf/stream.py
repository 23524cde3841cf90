"""glTF streaming clean (what ``rotclean clean x.glb`` runs): one channel decoded at a time
from a memory-mapped input, encoded at once, same plan and writer as ``write``."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ...core.problems import Problem
from ...model import CUBICSPLINE, KeyPatch
from ...options import DEFAULTS, CleanOptions
from .. import by_name
from ..paths import check_destination
from . import binary as gb
from .plan import Payload, _Change, change_for, plan_changes, requantize
from .reader import FORMAT, GltfAsset, iter_channels, open_gltf
from .writer import write_plan

#: drop the input's resident mapped pages after about this many bytes have been decoded
_RELEASE_EVERY = 32 << 20
#: a changed float32 output is kept as a patch of its stored keys when fewer than
#: 1/_PATCH_FRACTION of its keys changed (otherwise as its whole new array)
_PATCH_FRACTION = 8


def _change(orig, new, options, src):
    """The :class:`~.plan._Change` that writes ``new``, the cleaned ``orig``: a channel, or a
    :class:`KeyPatch` of ``orig`` (``clean_channel(..., patch=True)``), whose output is
    written from the stored keys and the patch (:func:`_patched`) when it is a FLOAT one,
    otherwise from ``patch.channel()``."""
    if isinstance(new, KeyPatch):
        old = orig.values
        if (orig.meta.get("component_type") != gb.FLOAT or orig.interpolation == CUBICSPLINE
                or old.ndim != 2 or old.shape[1] != 4 or new.keys.dtype != old.dtype):
            new = new.channel()
        else:
            payload = Payload(new.new_values, gb.FLOAT, False, old.shape[0], 4)
            return _Change(orig.interpolation, _patched(orig, new, payload), None)
    change = change_for(new, orig, options, src)
    change.output = _patched(orig, new, change.output)
    return change


def _patched(orig, new, payload):
    """``payload`` (the new output data of ``orig``'s channel) as a patch of the stored keys:
    for a FLOAT output handed over as its stored float32 array (``stored_float``) whose new
    float32 values differ from it in few keys (a :class:`KeyPatch` ``new`` names them;
    otherwise they are found bitwise: a fix-only clean's sign flips and normalized keys), a
    payload that rebuilds the new array when written, from the input (memory-mapped) and the
    changed keys; otherwise ``payload`` encoded now. So a fix-only clean does not hold a new
    copy of every output until the write (nor fault in its pages): each is rebuilt in turn,
    written and dropped. The bytes written are the same."""
    old = orig.values
    if isinstance(new, KeyPatch):
        vals, rows = None, new.rows
        interp, shape, dtype, contiguous = orig.interpolation, old.shape, new.keys.dtype, True
    else:
        vals = new.values
        interp, shape, dtype = new.interpolation, vals.shape, vals.dtype
        contiguous = vals.flags.c_contiguous
    if (payload.ctype != gb.FLOAT or payload.build is None or orig.interpolation == CUBICSPLINE
            or interp == CUBICSPLINE or old.dtype != np.float32
            or dtype != np.float32 or shape != old.shape or len(shape) != 2
            or shape[1] != 4 or payload.count != old.shape[0]
            or not (old.flags.c_contiguous and contiguous)):
        return payload.encode_now()
    if vals is not None:
        ne = vals.view(np.uint32) != old.view(np.uint32)      # bitwise (NaN, -0.0 included)
        rows = np.flatnonzero(ne.view(np.uint32).reshape(-1))  # a key's 4 bools as one word
    if rows.size * _PATCH_FRACTION >= old.shape[0]:
        return payload.encode_now()
    keys = new.keys if vals is None else vals[rows]

    def fill(out, old=old, rows=rows, keys=keys):      # (holds the keys, not the channel:
        np.copyto(out, old)                             # each channel is freed in turn)
        out[rows] = keys

    def build():
        out = np.empty_like(old)
        fill(out)
        return out
    return Payload(build, payload.ctype, payload.norm, payload.count, payload.ncomp,
                   fill=fill)


def _results(channels, fn, workers: int):
    """(channel, fn(channel)) in the channels' order; with ``workers > 1`` the calls run in
    that many threads (numpy releases the GIL in its loops), at most ``2 * workers`` channels
    ahead of the one taken (so that one slow channel does not leave the others' threads
    idle; a channel waiting here is a few views of the mapped input)."""
    if workers <= 1:
        for ch in channels:
            yield ch, fn(ch)
        return
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor
    with ThreadPoolExecutor(workers, thread_name_prefix="rotclean-stream") as pool:
        pending = deque()
        try:
            for ch in channels:
                pending.append((ch, pool.submit(fn, ch)))
                if len(pending) > 2 * workers:
                    c, f = pending.popleft()
                    yield c, f.result()
            while pending:
                c, f = pending.popleft()
                yield c, f.result()
        finally:
            for _, f in pending:
                f.cancel()


def stream_file(src, dst, fn, *, overwrite: bool = False,
                options: CleanOptions = DEFAULTS, workers: int = 1) -> list[Problem]:
    """Read ``src``, pass each rotation channel through ``fn`` and write the result to ``dst``
    (``None``: everything but the write, a dry run); returns the file-level warnings.

    ``fn(channel) -> channel`` returns the same object when nothing changed (as
    ``clean_channel`` does), or a :class:`~pipeline.model.KeyPatch` of it (``clean_channel(...,
    patch=True)``: the keys that changed). The output is the file ``write(asset, dst)`` gives after
    ``read`` + replacing each channel by ``fn(channel)``, but only one channel is decoded
    (float64) at a time: the input is memory-mapped, each changed channel is encoded into
    its stored component type as soon as ``fn`` returns, and its float64 arrays dropped.
    Peak memory is about the input's animation data once (plus the mapped pages in use),
    not three float64 copies of it.

    ``workers > 1``: ``fn`` runs on that many channels at once in threads (it must be
    thread-safe; its results are still taken in order), for the costly ``fn`` of ``reduce``."""
    src = Path(src)
    if dst is not None:
        dst = Path(dst)
        check_destination(by_name("gltf"), dst)
    doc, buffers, container, json_chunk = open_gltf(src, mapped=True)
    warnings: list[Problem] = []
    members, changes = [], {}
    mapped = 0  # bytes of mapped input decoded since its pages were last released
    channels = iter_channels(doc, buffers, src, warnings, cache_size=4, stored_float=True)
    for ch, new in _results(channels, fn, workers):
        members.append((ch.key, ch.meta))
        # the write reads the stored keys of an unchanged channel or a patch again (so
        # dropping their pages now would not lower the peak, only fault them in twice)
        rereads = dst is not None
        if new is not ch or requantize(ch, options):
            change = changes[ch.key] = _change(ch, new, options, src)
            rereads = rereads and change.output.build is not None
        if not rereads:
            mapped += ch.values.nbytes * (3 if ch.in_tangents is not None else 1)
        ch = new = None
        if mapped >= _RELEASE_EVERY:  # decoded pages are not needed again (kept views are
            mapped = 0                # re-read from the page cache when written)
            for b in buffers:
                gb.release_pages(b)
    plan = plan_changes(doc, buffers, members, changes, src)
    if dst is not None:
        asset = GltfAsset(path=src, format=FORMAT, channels=[], doc=doc, buffers=buffers,
                          container=container, source_json=bytes(json_chunk))
        write_plan(asset, plan, dst, overwrite=overwrite)
    return warnings
