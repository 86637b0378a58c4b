"""The ctypes definitions must not drift from proto: compare them with the layouts the Rust
side exports (``cargo run -p panoptes-proto --example layouts``: names, offsets, sizes, types,
``#[type_name]``s)."""

import ctypes
import json
import os
import shutil
import subprocess

import numpy as np
import pytest

import panoptes

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".."))


def rust_layouts():
    """``$PANOPTES_LAYOUTS_JSON`` (a file), ``$PANOPTES_LAYOUTS`` (the built example binary),
    else ``cargo run`` in the repository."""
    path = os.environ.get("PANOPTES_LAYOUTS_JSON")
    if path:
        with open(path) as f:
            return json.load(f)
    binary = os.environ.get("PANOPTES_LAYOUTS")
    if binary:
        cmd = [binary]
    elif shutil.which("cargo") and os.path.exists(os.path.join(REPO, "proto", "Cargo.toml")):
        cmd = ["cargo", "run", "-q", "-p", "panoptes-proto", "--example", "layouts"]
    else:
        if os.environ.get("CI") == "true":
            pytest.fail("no way to get the Rust layouts: set PANOPTES_LAYOUTS")
        pytest.skip("set PANOPTES_LAYOUTS to target/debug/examples/layouts")
    out = subprocess.run(cmd, cwd=REPO, check=True, capture_output=True, text=True).stdout
    return json.loads(out)


@pytest.fixture(scope="module")
def layouts():
    return {t["rust_name"]: t for t in rust_layouts()}


def test_every_rust_type_has_a_python_twin(layouts):
    assert set(layouts) == set(panoptes.WIRE_TYPES)


@pytest.mark.parametrize("name", sorted(panoptes.WIRE_TYPES))
def test_layout_matches(layouts, name):
    rust = layouts[name]
    py = panoptes.layout_of(panoptes.WIRE_TYPES[name])
    assert py["type_name"] == rust["type_name"]
    assert (py["size"], py["align"]) == (rust["size"], rust["align"])
    assert [(f["name"], f["offset"], f["size"], f["type"]) for f in py["fields"]] == [
        (f["name"], f["offset"], f["size"], f["type"]) for f in rust["fields"]
    ]


@pytest.mark.parametrize(
    "dtype,name",
    [(panoptes.EVENT_DTYPE, "Event"), (panoptes.IMU_DTYPE, "ImuSample"),
     (panoptes.TRIGGER_DTYPE, "Trigger")],
)
def test_numpy_dtypes_match(layouts, dtype, name):
    rust = layouts[name]
    assert dtype.itemsize == rust["size"]
    fields = {f["name"]: f for f in rust["fields"]}
    for field, (sub, offset) in dtype.fields.items():
        assert fields[field]["offset"] == offset, field
        assert fields[field]["size"] == sub.itemsize, field
        scalar = sub.base if sub.subdtype else sub
        kind = {"i": "i", "u": "u", "f": "f"}[scalar.kind]
        want = f"{kind}{scalar.itemsize * 8}"
        if sub.subdtype:
            want += f"[{sub.shape[0]}]"
        assert fields[field]["type"] == want, field
        assert scalar.byteorder in ("<", "|", "="), field
    # Every Rust field but the padding is in the dtype.
    assert set(fields) - set(dtype.fields) <= {"pad", "reserved"}


def test_event_dtype_is_the_contract():
    d = panoptes.EVENT_DTYPE
    assert d.itemsize == 16
    assert [(n, d.fields[n][0].str, d.fields[n][1]) for n in d.names] == [
        ("t", "<i8", 0), ("x", "<u2", 8), ("y", "<u2", 10), ("p", "|u1", 12)]
    assert ctypes.sizeof(panoptes.Event) == 16 and np.dtype(panoptes.Event).itemsize == 16
