"""Hypothesis strategies that damage valid files, and the fuzzer's settings (see docs/fuzzing.md).

- :func:`byte_mutations`: flips, overwrites (with the integers that break length fields),
  insertions, deletions and a truncation, half of them in the first 4 KiB where headers live;
- :func:`json_mutations`: a JSON document with values replaced (extreme numbers, wrong types,
  deep nesting), keys deleted and list items duplicated, at random paths;
- :func:`glb_json_mutations`: the JSON chunk of a ``.glb`` mutated and the container re-packed
  with consistent lengths, so the damage reaches the glTF reader rather than the GLB framing.

:data:`FUZZ` holds the settings: ``ARMO_FUZZ_EXAMPLES`` examples per property (default 12, a
short run for ``.ci/run``), no example database, no deadline (reads cross a process), and,
in the short run, a fixed sequence of examples and no shrinking, so CI is repeatable and fast.
"""

from __future__ import annotations

import copy
import json
import os
import struct
from typing import Any

from hypothesis import HealthCheck, Phase, settings
from hypothesis import strategies as st

#: Examples per property; the short default keeps the whole fuzz run under a minute on 2 cores.
EXAMPLES = int(os.environ.get("ARMO_FUZZ_EXAMPLES", "12"))
LONG_RUN = "ARMO_FUZZ_EXAMPLES" in os.environ

FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    database=None,
    derandomize=not LONG_RUN,
    phases=(Phase.explicit, Phase.generate, Phase.shrink) if LONG_RUN else (Phase.explicit, Phase.generate),
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example,
                           HealthCheck.function_scoped_fixture],
)

#: Integers that break length, count and offset fields.
EDGE_U32 = [0, 1, 7, 8, 0x7F, 0x80, 0xFF, 0x100, 0xFFFF, 0x10000, 0x7FFFFFFF, 0x80000000, 0xFFFFFFF8, 0xFFFFFFFF]
EDGE_NUMBERS = [0, -1, 1, 2**31 - 1, 2**31, 2**32, 2**53 + 1, 2**63, -(2**63), 1e300, -1e300, 1e-300, 0.5, 3.0]


@st.composite
def byte_mutations(draw: Any, seed: bytes, *, head: int = 4096) -> bytes:
    """``seed`` with 1 to 4 random damages (see the module doc)."""
    data = bytearray(seed)
    for _ in range(draw(st.integers(1, 4))):
        if not data:
            break
        limit = min(len(data), head) if draw(st.booleans()) else len(data)
        at = draw(st.integers(0, limit - 1))
        kind = draw(st.sampled_from(["flip", "byte", "u32", "insert", "delete", "truncate"]))
        if kind == "flip":
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif kind == "byte":
            data[at] = draw(st.integers(0, 255))
        elif kind == "u32":
            order = draw(st.sampled_from("<>"))
            data[at : at + 4] = struct.pack(order + "I", draw(st.sampled_from(EDGE_U32)))
        elif kind == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=16))
        elif kind == "delete":
            del data[at : at + draw(st.integers(1, 64))]
        else:
            del data[at:]
    return bytes(data)


def _json_values() -> st.SearchStrategy:
    leaves = (
        st.none() | st.booleans() | st.sampled_from(EDGE_NUMBERS) | st.integers(-(2**70), 2**70)
        | st.floats(allow_nan=False) | st.text(max_size=8)
    )
    return st.recursive(leaves, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3), max_leaves=8)


def _paths(document: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (tuple of keys and indices) into ``document``, containers included."""
    found = [prefix]
    if isinstance(document, dict):
        for key, value in document.items():
            found += _paths(value, prefix + (key,))
    elif isinstance(document, list):
        for i, value in enumerate(document[:64]):  # long data arrays: their first items suffice
            found += _paths(value, prefix + (i,))
    return found


@st.composite
def json_mutations(draw: Any, document: Any, *, allow_none: bool = True) -> Any:
    """A deep copy of ``document`` with 1 to 3 random changes (``allow_none=False`` for TOML)."""
    document = copy.deepcopy(document)
    values = _json_values() if allow_none else _json_values().filter(lambda v: "None" not in repr(v))
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(document) if p]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = document
        for key in path[:-1]:
            parent = parent[key]
        key = path[-1]
        kind = draw(st.sampled_from(["replace", "edge", "delete", "duplicate", "nest"]))
        if kind == "replace":
            parent[key] = draw(values)
        elif kind == "edge":
            parent[key] = draw(st.sampled_from(EDGE_NUMBERS))
        elif kind == "delete":
            del parent[key]
        elif kind == "duplicate" and isinstance(parent, list):
            parent.insert(key, copy.deepcopy(parent[key]))
        else:
            parent[key] = [parent[key]] * draw(st.integers(0, 3))
    return document


GLB_MAGIC, JSON_CHUNK, BIN_CHUNK = b"glTF", 0x4E4F534A, 0x004E4942


def split_glb(glb: bytes) -> tuple[dict, bytes]:
    """The JSON document and the binary chunk of a ``.glb``."""
    json_length, _ = struct.unpack_from("<II", glb, 12)
    document = json.loads(glb[20 : 20 + json_length])
    rest = glb[20 + json_length :]
    binary = rest[8:] if len(rest) >= 8 and struct.unpack_from("<I", rest, 4)[0] == BIN_CHUNK else b""
    return document, binary


def join_glb(document: Any, binary: bytes) -> bytes:
    """A ``.glb`` of ``document`` and ``binary``, lengths and padding as the spec asks."""
    text = json.dumps(document).encode("utf-8")
    text += b" " * (-len(text) % 4)
    binary += b"\0" * (-len(binary) % 4)
    chunks = struct.pack("<II", len(text), JSON_CHUNK) + text
    if binary:
        chunks += struct.pack("<II", len(binary), BIN_CHUNK) + binary
    return GLB_MAGIC + struct.pack("<II", 2, 12 + len(chunks)) + chunks


@st.composite
def glb_json_mutations(draw: Any, glb: bytes) -> bytes:
    """``glb`` with its JSON chunk mutated by :func:`json_mutations`, re-packed."""
    document, binary = split_glb(glb)
    return join_glb(draw(json_mutations(document)), binary)
