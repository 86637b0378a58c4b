"""Reads the SLAM settings `panoptes optics export` wrote with the SLAM systems' own parsers'
equivalents and compares every value with the calibration's.

- ORB-SLAM3 files: OpenCV's `cv2.FileStorage` (what ORB-SLAM3's Settings.cc uses). Reals must be
  REAL nodes (ORB-SLAM3's readParameter<float> refuses INT ones), ints INT nodes, strings
  STRING nodes, `!!opencv-matrix` entries 4x4 float32 matrices.
- stella_vslam files: PyYAML (`yaml.safe_load`); reals must load as float, ints as int.
- Masks: `cv2.imread` (8-bit, one channel, the view's size); a pixel is 0 exactly where every
  given `optics map` (float32 (H, W, 2), NaN where unseen) is NaN, 255 elsewhere.

Usage: check_slam.py MANIFEST.json. The manifest is a list of
`{"kind": "orbslam3"|"stella"|"mask", "path": ..., "expected": {...}}` (for a mask:
`{"kind": "mask", "path": ..., "maps": [npy, ...], "width": W, "height": H, "blind_region":
bool}`, the last saying some pixels must be unseen); `expected`
maps keys (stella: `Section.key`) to numbers, strings, `{"int": n}` or `{"matrix": 4x4}`.
Prints one JSON line per entry (`status` "ok" or the failures) and exits 1 on any failure.
"""

import json
import math
import sys

import cv2
import numpy as np
import yaml

# float32 has a 24-bit significand: relative rounding error at most 2^-24.
F32_REL = 2.0**-23


def close(got, want, f32):
    tol = (F32_REL * abs(want) + 1e-30) if f32 else 1e-12 * max(1.0, abs(want))
    return math.isfinite(got) and abs(got - want) <= tol


def check_orbslam3(entry):
    errors = []
    fs = cv2.FileStorage(entry["path"], cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        return ["cv2.FileStorage could not open the file"]
    for key, want in entry["expected"].items():
        node = fs.getNode(key)
        if node.empty():
            errors.append(f"{key}: missing")
        elif isinstance(want, dict) and "matrix" in want:
            if not node.isMap():
                errors.append(f"{key}: not an opencv-matrix")
                continue
            mat = node.mat()
            if mat is None or mat.shape != (4, 4) or mat.dtype != np.float32:
                errors.append(f"{key}: {None if mat is None else (mat.shape, mat.dtype)}, "
                              "want 4x4 float32")
                continue
            w = np.array(want["matrix"], dtype=np.float64)
            tol = F32_REL * np.abs(w) + 1e-30
            if not np.all(np.abs(mat.astype(np.float64) - w) <= tol):
                errors.append(f"{key}: {mat.tolist()} != {w.tolist()}")
        elif isinstance(want, dict) and "int" in want:
            if not node.isInt() or int(node.real()) != want["int"]:
                errors.append(f"{key}: want INT {want['int']}, got type {node.type()} "
                              f"{node.real()}")
        elif isinstance(want, str):
            if not node.isString() or node.string() != want:
                errors.append(f"{key}: want string {want!r}, got {node.string()!r}")
        else:
            if not node.isReal():
                errors.append(f"{key}: not a REAL node (type {node.type()})")
            # ORB-SLAM3 reads these as float: compare within float32 rounding of the text,
            # and the text itself to the double.
            elif not close(node.real(), float(want), False):
                errors.append(f"{key}: {node.real()!r} != {want!r}")
            elif not close(float(np.float32(node.real())), float(want), True):
                errors.append(f"{key}: float32 {np.float32(node.real())} != {want!r}")
    for key in entry.get("absent", []):
        if not fs.getNode(key).empty():
            errors.append(f"{key}: present, should not be")
    fs.release()
    return errors


def check_stella(entry):
    errors = []
    with open(entry["path"], encoding="utf-8") as f:
        doc = yaml.safe_load(f)
    for key, want in entry["expected"].items():
        node = doc
        for part in key.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        if node is None:
            errors.append(f"{key}: missing")
        elif isinstance(want, dict) and "int" in want:
            if type(node) is not int or node != want["int"]:
                errors.append(f"{key}: want int {want['int']}, got {node!r}")
        elif isinstance(want, str):
            if node != want:
                errors.append(f"{key}: want {want!r}, got {node!r}")
        elif type(node) is not float:
            errors.append(f"{key}: {node!r} is not a float")
        elif not close(node, float(want), False):
            errors.append(f"{key}: {node!r} != {want!r}")
    for key in entry.get("absent", []):
        section, name = key.split(".")
        if name in doc.get(section, {}):
            errors.append(f"{key}: present, should not be")
    return errors


def check_mask(entry):
    img = cv2.imread(entry["path"], cv2.IMREAD_UNCHANGED)
    if img is None:
        return ["cv2.imread could not read the mask"]
    if img.dtype != np.uint8 or img.shape != (entry["height"], entry["width"]):
        return [f"mask is {img.shape} {img.dtype}, want ({entry['height']}, {entry['width']}) "
                "uint8"]
    seen = np.zeros(img.shape, dtype=bool)
    for path in entry["maps"]:
        m = np.load(path)
        if m.shape != (entry["height"], entry["width"], 2):
            return [f"{path}: map shape {m.shape}"]
        seen |= ~np.isnan(m[..., 0])
    errors = []
    if not np.all(np.isin(img, [0, 255])):
        errors.append("mask has values other than 0 and 255")
    wrong = int(np.count_nonzero((img == 0) == seen))
    if wrong:
        errors.append(f"{wrong} pixels where mask == 0 differs from 'no map sees it'")
    if not seen.any() or (entry.get("blind_region") and seen.all()):
        errors.append(f"degenerate mask: {int(seen.sum())} of {seen.size} seen")
    return errors


def main():
    with open(sys.argv[1], encoding="utf-8") as f:
        manifest = json.load(f)
    failed = False
    for entry in manifest:
        check = {"orbslam3": check_orbslam3, "stella": check_stella, "mask": check_mask}
        try:
            errors = check[entry["kind"]](entry)
        except Exception as e:  # a parser refusing the file is a failure to report
            errors = [f"{type(e).__name__}: {e}"]
        failed |= bool(errors)
        print(json.dumps({"path": entry["path"], "kind": entry["kind"],
                          "status": "ok" if not errors else "failed", "errors": errors,
                          "checked": len(entry.get("expected", {}))}))
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
