#!/usr/bin/env python3
"""Save one frame of a frames service as .npy (any pixel format) or, for 8-bit gray/RGB/BGR/
RGBA frames, as a binary PPM/PGM image (no imaging library needed).

    python snapshot.py pano/frames snapshot.ppm
    python snapshot.py dvs-ts/frames surface.npy     # (2, H, W) float32
"""

import argparse

import numpy as np

import panoptes


def write_pnm(path, image):
    if image.ndim == 2:
        magic, img = b"P5", image
    elif image.shape[-1] == 3:
        magic, img = b"P6", image
    elif image.shape[-1] == 4:
        magic, img = b"P6", image[..., :3]
    else:
        raise ValueError(f"cannot write {image.shape} as PNM")
    h, w = img.shape[:2]
    with open(path, "wb") as f:
        f.write(b"%s\n%d %d\n255\n" % (magic, w, h))
        f.write(np.ascontiguousarray(img).tobytes())


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("service", nargs="?", default="pano/frames")
    ap.add_argument("out", nargs="?", default="snapshot.ppm")
    ap.add_argument("--timeout-s", type=float, default=5.0)
    args = ap.parse_args()

    client = panoptes.Client()
    with client.subscribe(args.service) as sub:
        frame = sub.latest(timeout=args.timeout_s)
        if frame is None:
            raise SystemExit(f"no frame from {args.service} within {args.timeout_s} s")
        with frame:
            image = frame.array  # a view into shared memory, valid inside this block
            if args.out.endswith(".npy"):
                np.save(args.out, image.copy())
            else:
                if frame.pixel_format == panoptes.PixelFormat.BGR8:
                    image = image[..., ::-1]
                if image.dtype != np.uint8 or frame.plane_count > 1:
                    raise SystemExit(f"{frame.pixel_format_name} frames: use a .npy output")
                write_pnm(args.out, image)
            print(f"{args.out}: seq {frame.seq}, {frame.width}x{frame.height} "
                  f"{frame.pixel_format_name}, shape {image.shape}")
            del image


if __name__ == "__main__":
    main()
