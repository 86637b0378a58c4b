//! Kernels against exact f64 references; SIMD vs scalar; threads vs single thread; borders.
#![allow(
    clippy::unwrap_used,
    clippy::too_many_arguments,
    clippy::type_complexity
)]

mod common;

use common::*;
use panoptes_remap::*;
use panoptes_simd::Level;

fn remapper(threads: usize, simd: bool, border: [u8; 4]) -> Remapper {
    Remapper::new(RemapOptions {
        threads,
        border,
        simd,
        ..RemapOptions::default()
    })
    .unwrap()
}

const BORDER: [u8; 4] = [7, 99, 201, 33];

/// Runs one packed case, returns the max |ours - exact| and checks every variant is identical.
fn packed_case(
    format: PixelFormat,
    c: usize,
    seed: u64,
    sw: usize,
    sh: usize,
    ow: usize,
    oh: usize,
) -> f64 {
    let mut rng = Rng::new(seed);
    let src_stride = sw * c + 5;
    let img = random_bytes(&mut rng, src_stride * sh);
    let map = random_map(&mut rng, ow * oh, sw, sh);
    let lut = Lut::from_map(&map, ow, oh, sw, sh).unwrap();
    let src = SrcImage::packed(format, &img, sw, sh, src_stride).unwrap();
    let out_stride = ow * c + 3;
    let mut reference: Option<Vec<u8>> = None;
    // (threads, simd, highest level): scalar, AVX-512 (where the CPU has it), AVX2, NEON.
    for (threads, simd, max) in [
        (1, false, Level::Avx512),
        (1, true, Level::Avx512),
        (1, true, Level::Avx2),
        (1, true, Level::Neon),
        (2, false, Level::Avx512),
        (3, true, Level::Avx512),
        (3, true, Level::Avx2),
        (7, true, Level::Avx512),
    ] {
        let mut out = vec![0xA5u8; out_stride * oh];
        let mut r = remapper(threads, simd, BORDER);
        r.set_max_level(max);
        r.remap(&lut, &src, &mut out, out_stride).unwrap();
        for r in 0..oh {
            assert!(
                out[r * out_stride + ow * c..(r + 1) * out_stride]
                    .iter()
                    .all(|&b| b == 0xA5),
                "padding touched"
            );
        }
        match &reference {
            None => reference = Some(out),
            Some(want) => assert_eq!(
                want,
                &out,
                "threads={threads} simd={simd} max={max} ({}) differs from scalar single-thread",
                r.simd_kernels()
            ),
        }
    }
    let out = reference.unwrap();
    let mut max_err = 0.0f64;
    for oy in 0..oh {
        for ox in 0..ow {
            let [x, y] = map[oy * ow + ox];
            let o = &out[oy * out_stride + ox * c..][..c];
            match clamp_pos(x, y, sw, sh) {
                None => assert_eq!(o, &BORDER[..c], "border at ({ox},{oy}) map ({x},{y})"),
                Some((px, py)) => {
                    for ch in 0..c {
                        let exact = bilinear(px, py, sw, sh, |xx, yy| {
                            f64::from(img[yy * src_stride + xx * c + ch])
                        });
                        let err = (f64::from(o[ch]) - exact).abs();
                        max_err = max_err.max(err);
                        assert!(
                            err <= 1.0,
                            "{format:?} ({ox},{oy}) ch {ch}: {} vs exact {exact}",
                            o[ch]
                        );
                    }
                }
            }
        }
    }
    max_err
}

#[test]
fn packed_kernels_within_one_lsb_of_exact_bilinear() {
    for (format, c) in [
        (PixelFormat::Gray8, 1),
        (PixelFormat::Rgb8, 3),
        (PixelFormat::Rgba8, 4),
    ] {
        let mut worst = 0.0f64;
        for (seed, sw, sh, ow, oh) in [
            (1, 37, 23, 61, 17),
            (2, 2, 2, 9, 5),
            (3, 130, 71, 203, 40),
            (4, 5, 64, 3, 33),
        ] {
            worst = worst.max(packed_case(format, c, seed, sw, sh, ow, oh));
        }
        eprintln!("{format:?}: max |ours - exact bilinear| = {worst:.4} LSB");
        // Documented bound: 0.5 (rounding) + 2 * 255 / 2^15 (fractions) + 1/256 (Q7 step).
        assert!(worst < 0.53, "{format:?}: {worst}");
    }
}

#[test]
fn smooth_maps_with_many_pixels_simd_equals_scalar() {
    // A rotation/scale map over a big image exercises the SIMD main loop on long rows.
    let (sw, sh, ow, oh) = (640, 480, 800, 600);
    let mut rng = Rng::new(9);
    for (format, c) in [
        (PixelFormat::Gray8, 1),
        (PixelFormat::Rgb8, 3),
        (PixelFormat::Rgba8, 4),
    ] {
        let img = random_bytes(&mut rng, sw * sh * c);
        let map: Vec<[f32; 2]> = (0..ow * oh)
            .map(|i| {
                let (x, y) = ((i % ow) as f32 - 400.0, (i / ow) as f32 - 300.0);
                let (s, co) = 0.3f32.sin_cos();
                [
                    0.8 * (co * x - s * y) + 320.0,
                    0.8 * (s * x + co * y) + 240.0,
                ]
            })
            .collect();
        let lut = Lut::from_map(&map, ow, oh, sw, sh).unwrap();
        let src = SrcImage::packed(format, &img, sw, sh, sw * c).unwrap();
        let mut a = vec![0u8; ow * oh * c];
        let mut b = vec![1u8; ow * oh * c];
        remapper(1, false, BORDER)
            .remap(&lut, &src, &mut a, ow * c)
            .unwrap();
        remapper(2, true, BORDER)
            .remap(&lut, &src, &mut b, ow * c)
            .unwrap();
        // The AVX2 packed kernels (AVX-512 forbidden) give the same bytes too.
        let mut avx2 = remapper(1, true, BORDER);
        avx2.set_max_level(Level::Avx2);
        let mut d = vec![2u8; ow * oh * c];
        avx2.remap(&lut, &src, &mut d, ow * c).unwrap();
        assert!(a == d, "{format:?}: AVX2 kernels differ from scalar");
        assert_eq!(a, b);
    }
}

#[test]
fn border_rules() {
    let (sw, sh) = (4, 3);
    let img: Vec<u8> = (0..(sw * sh) as u8).map(|v| v * 10).collect();
    let map = [
        [-0.5, -0.5],                       // corner, inside: pixel (0, 0)
        [-0.501, 0.0],                      // just outside
        [sw as f32 - 0.5, sh as f32 - 0.5], // far corner, inside: pixel (3, 2)
        [sw as f32 - 0.49, 1.0],            // just outside
        [f32::NAN, 1.0],                    // NaN
        [1.0, f32::INFINITY],               // infinite
        [3.25, 1.5],                        // half-pixel band on the right: replicate column 3
        [1.5, -0.25],                       // half-pixel band on the top: replicate row 0
    ];
    let lut = Lut::from_map(&map, map.len(), 1, sw, sh).unwrap();
    assert_eq!(lut.border_pixels(), 4);
    let src = SrcImage::packed(PixelFormat::Gray8, &img, sw, sh, sw).unwrap();
    let mut out = vec![0u8; map.len()];
    remapper(1, true, [200, 0, 0, 0])
        .remap(&lut, &src, &mut out, map.len())
        .unwrap();
    let at = |x: usize, y: usize| img[y * sw + x];
    let col3 = (u32::from(at(3, 1)) + u32::from(at(3, 2))).div_ceil(2) as u8;
    let row0 = (u32::from(at(1, 0)) + u32::from(at(2, 0))).div_ceil(2) as u8;
    assert_eq!(
        out,
        vec![at(0, 0), 200, at(3, 2), 200, 200, 200, col3, row0]
    );
}

#[test]
fn all_nan_map_gives_border_colour_everywhere() {
    let map = vec![[f32::NAN, f32::NAN]; 50 * 7];
    let lut = Lut::from_map(&map, 50, 7, 8, 8).unwrap();
    let img = vec![128u8; 8 * 8 * 3];
    let src = SrcImage::packed(PixelFormat::Rgb8, &img, 8, 8, 24).unwrap();
    let mut out = vec![0u8; 50 * 7 * 3];
    remapper(2, true, BORDER)
        .remap(&lut, &src, &mut out, 150)
        .unwrap();
    assert!(out.chunks(3).all(|p| p == &BORDER[..3]));
}

/// Float reference of YUYV / NV12 -> RGB: bilinear luma at the clamped position, bilinear chroma
/// at the documented siting, exact float conversion, clamp.
fn yuv_reference(
    format: PixelFormat,
    m: YuvMatrix,
    px: f64,
    py: f64,
    w: usize,
    h: usize,
    luma: &dyn Fn(usize, usize) -> f64,
    chroma: &dyn Fn(usize, usize, usize) -> f64,
) -> [f64; 3] {
    let y = bilinear(px, py, w, h, luma);
    let cw = w / 2;
    let (cx, cy, chh) = match format {
        PixelFormat::Yuyv => ((px / 2.0).clamp(0.0, cw as f64 - 1.0), py, h),
        _ => (
            (px / 2.0).clamp(0.0, cw as f64 - 1.0),
            ((py - 0.5) / 2.0).clamp(0.0, (h / 2) as f64 - 1.0),
            h / 2,
        ),
    };
    let u = bilinear(cx, cy, cw, chh, |a, b| chroma(a, b, 0));
    let v = bilinear(cx, cy, cw, chh, |a, b| chroma(a, b, 1));
    m.to_rgb_f64(y, u, v).map(|c| c.clamp(0.0, 255.0))
}

#[test]
fn yuv_kernels_against_float_reference() {
    for m in [YuvMatrix::Bt601, YuvMatrix::Bt709] {
        for (seed, w, h, ow, oh) in [
            (11u64, 36usize, 20usize, 57usize, 23usize),
            (12, 4, 4, 9, 9),
            (13, 100, 62, 80, 41),
            (14, 64, 40, 600, 21),
        ] {
            let mut rng = Rng::new(seed);
            let map = random_map(&mut rng, ow * oh, w, h);
            let lut = Lut::from_map(&map, ow, oh, w, h).unwrap();
            // Limited-range content so the clamp rarely hides errors.
            let mut rnd = |n: usize| {
                (0..n)
                    .map(|_| 16 + (rng.next_u64() % 225) as u8)
                    .collect::<Vec<u8>>()
            };
            let ys = w + 6;
            let yuyv_stride = 2 * w + 4;
            let yuyv = rnd(yuyv_stride * h);
            let nv12_y = rnd(ys * h);
            let nv12_uv = rnd(ys * (h / 2));
            let cases: [(
                PixelFormat,
                SrcImage<'_>,
                Box<dyn Fn(usize, usize) -> f64>,
                Box<dyn Fn(usize, usize, usize) -> f64>,
            ); 2] = [
                (
                    PixelFormat::Yuyv,
                    SrcImage::packed(PixelFormat::Yuyv, &yuyv, w, h, yuyv_stride).unwrap(),
                    Box::new(|x, y| f64::from(yuyv[y * yuyv_stride + 2 * x])),
                    Box::new(|x, y, c| f64::from(yuyv[y * yuyv_stride + 4 * x + 1 + 2 * c])),
                ),
                (
                    PixelFormat::Nv12,
                    SrcImage::nv12(&nv12_y, ys, &nv12_uv, ys, w, h).unwrap(),
                    Box::new(|x, y| f64::from(nv12_y[y * ys + x])),
                    Box::new(|x, y, c| f64::from(nv12_uv[y * ys + 2 * x + c])),
                ),
            ];
            for (format, src, luma, chroma) in &cases {
                let mut outs = Vec::new();
                for (threads, simd) in [(1, false), (1, true), (2, true), (3, false)] {
                    let mut r = Remapper::new(RemapOptions {
                        threads,
                        border: BORDER,
                        yuv: m,
                        simd,
                    })
                    .unwrap();
                    let mut out = vec![0u8; ow * oh * 3];
                    r.remap(&lut, src, &mut out, ow * 3).unwrap();
                    outs.push(out);
                }
                assert!(
                    outs.windows(2).all(|p| p[0] == p[1]),
                    "{format:?}: threads / SIMD outputs differ"
                );
                let out = &outs[0];
                let mut worst = 0.0f64;
                for i in 0..ow * oh {
                    let [x, y] = map[i];
                    let o = &out[i * 3..i * 3 + 3];
                    match clamp_pos(x, y, w, h) {
                        None => assert_eq!(o, &BORDER[..3]),
                        Some((px, py)) => {
                            let r = yuv_reference(*format, m, px, py, w, h, luma, chroma);
                            for c in 0..3 {
                                let e = (f64::from(o[c]) - r[c]).abs();
                                worst = worst.max(e);
                                assert!(
                                    e <= 1.0,
                                    "{format:?} {m:?} px {i} ch {c}: {} vs {}",
                                    o[c],
                                    r[c]
                                );
                            }
                        }
                    }
                }
                eprintln!(
                    "{format:?} {m:?} {w}x{h}: max |ours - float reference| = {worst:.4} LSB"
                );
            }
        }
    }
}

#[test]
fn nv12_chroma_ramp_bilinear_vs_nearest() {
    // Why chroma is bilinear: on a smooth chroma ramp our result agrees with the float reference
    // within 1 LSB, while nearest chroma (computed here for comparison) is off by several LSB.
    let (w, h) = (64, 32);
    let y: Vec<u8> = vec![120; w * h];
    let mut uv = vec![0u8; w * h / 2];
    for r in 0..h / 2 {
        for c in 0..w / 2 {
            uv[r * w + 2 * c] = (40 + 5 * c) as u8;
            uv[r * w + 2 * c + 1] = (200 - 4 * r) as u8;
        }
    }
    let map: Vec<[f32; 2]> = (0..w * h)
        .map(|i| [(i % w) as f32 * 0.93 + 0.3, (i / w) as f32 * 0.9 + 0.6])
        .collect();
    let lut = Lut::from_map(&map, w, h, w, h).unwrap();
    let src = SrcImage::nv12(&y, w, &uv, w, w, h).unwrap();
    let mut out = vec![0u8; w * h * 3];
    remapper(1, true, BORDER)
        .remap(&lut, &src, &mut out, w * 3)
        .unwrap();
    let mut worst = 0.0f64;
    let mut worst_nearest = 0.0f64;
    for i in 0..w * h {
        let (px, py) = clamp_pos(map[i][0], map[i][1], w, h).unwrap();
        let r = yuv_reference(
            PixelFormat::Nv12,
            YuvMatrix::Bt601,
            px,
            py,
            w,
            h,
            &|a, b| f64::from(y[b * w + a]),
            &|a, b, c| f64::from(uv[b * w + 2 * a + c]),
        );
        let near = YuvMatrix::Bt601
            .to_rgb_f64(
                120.0,
                f64::from(
                    uv[(((py - 0.5) / 2.0).round().clamp(0.0, 15.0) as usize) * w
                        + 2 * ((px / 2.0).round() as usize).min(31)],
                ),
                f64::from(
                    uv[(((py - 0.5) / 2.0).round().clamp(0.0, 15.0) as usize) * w
                        + 2 * ((px / 2.0).round() as usize).min(31)
                        + 1],
                ),
            )
            .map(|c| c.clamp(0.0, 255.0));
        for c in 0..3 {
            worst = worst.max((f64::from(out[i * 3 + c]) - r[c]).abs());
            worst_nearest = worst_nearest.max((near[c].round() - r[c]).abs());
        }
    }
    eprintln!(
        "NV12 chroma ramp: bilinear chroma max error {worst:.3} LSB, nearest chroma {worst_nearest:.3} LSB"
    );
    assert!(worst <= 1.0, "{worst}");
    assert!(worst_nearest > 2.0, "{worst_nearest}");
}

#[test]
fn blending_two_sources_matches_single_remap() {
    let (sw, sh, ow, oh) = (40, 30, 64, 20);
    let mut rng = Rng::new(21);
    let img_a = random_bytes(&mut rng, sw * sh * 3);
    let img_b = random_bytes(&mut rng, sw * sh * 3);
    let map: Vec<[f32; 2]> = (0..ow * oh)
        .map(|i| [(i % ow) as f32 * 0.55 + 0.2, (i / ow) as f32 * 1.3 + 0.4])
        .collect();
    let lut = Lut::from_map(&map, ow, oh, sw, sh).unwrap();
    let raw_a: Vec<f32> = (0..ow * oh).map(|i| (i % ow) as f32).collect();
    let raw_b: Vec<f32> = (0..ow * oh).map(|i| (ow - 1 - i % ow) as f32).collect();
    let mut wa = vec![0u16; ow * oh];
    let mut wb = vec![0u16; ow * oh];
    normalize_weights(&[&raw_a, &raw_b], &mut [&mut wa, &mut wb]).unwrap();
    assert!(
        wa.iter()
            .zip(&wb)
            .all(|(a, b)| u32::from(*a) + u32::from(*b) == u32::from(WEIGHT_ONE))
    );
    let sa = SrcImage::packed(PixelFormat::Rgb8, &img_a, sw, sh, sw * 3).unwrap();
    let sb = SrcImage::packed(PixelFormat::Rgb8, &img_b, sw, sh, sw * 3).unwrap();
    let gain_b = [1.0f32, 0.5, 1.25];
    for threads in [1, 2] {
        let mut r = remapper(threads, true, BORDER);
        let mut acc = BlendAccumulator::new(ow, oh, 3).unwrap();
        acc.clear();
        r.remap_weighted_accumulate(&mut acc, &lut, &wa, &sa, &[1.0, 1.0, 1.0])
            .unwrap();
        r.remap_weighted_accumulate(&mut acc, &lut, &wb, &sb, &gain_b)
            .unwrap();
        let mut out = vec![0u8; ow * oh * 3];
        acc.finish(&mut out, ow * 3).unwrap();
        for i in 0..ow * oh {
            let (px, py) = clamp_pos(map[i][0], map[i][1], sw, sh).unwrap();
            let (fa, fb) = (f64::from(wa[i]) / 32768.0, f64::from(wb[i]) / 32768.0);
            for c in 0..3 {
                let a = bilinear(px, py, sw, sh, |x, y| {
                    f64::from(img_a[(y * sw + x) * 3 + c])
                });
                let b = bilinear(px, py, sw, sh, |x, y| {
                    f64::from(img_b[(y * sw + x) * 3 + c])
                });
                let exact = (fa * a + fb * b * f64::from(gain_b[c])).min(255.0);
                let e = (f64::from(out[i * 3 + c]) - exact).abs();
                assert!(e <= 1.0, "px {i} ch {c}: {} vs {exact}", out[i * 3 + c]);
            }
        }
    }
}

#[test]
fn argument_errors() {
    let map = vec![[0.0f32, 0.0]; 6];
    assert!(matches!(
        Lut::from_map(&map, 4, 2, 4, 4),
        Err(RemapError::MapSize { .. })
    ));
    assert!(matches!(
        Lut::from_map(&map, 3, 2, 1, 4),
        Err(RemapError::Dimensions(DimensionError::SourceSize {
            width: 1,
            height: 4
        }))
    ));
    let lut = Lut::from_map(&map, 3, 2, 4, 4).unwrap();
    let img = vec![0u8; 4 * 4 * 3];
    let src = SrcImage::packed(PixelFormat::Rgb8, &img, 4, 4, 12).unwrap();
    let mut r = remapper(1, true, BORDER);
    let mut small = vec![0u8; 3 * 3 * 2 - 1];
    assert!(matches!(
        r.remap(&lut, &src, &mut small, 9),
        Err(RemapError::Buffer { .. })
    ));
    let other = SrcImage::packed(PixelFormat::Rgb8, &img, 2, 4, 6).unwrap();
    assert!(matches!(
        r.remap(&lut, &other, &mut [0u8; 18], 9),
        Err(RemapError::SourceSize { .. })
    ));
    assert!(SrcImage::packed(PixelFormat::Rgb8, &img[1..], 4, 4, 12).is_err());
    let odd = SrcImage::packed(PixelFormat::Yuyv, &img, 3, 4, 6).unwrap_err();
    assert_eq!(
        odd,
        RemapError::Dimensions(DimensionError::YuyvOddWidth { width: 3 })
    );
    assert_eq!(
        odd.to_string(),
        "unsupported dimensions: YUYV width 3 is odd"
    );
    let yuyv = SrcImage::packed(PixelFormat::Yuyv, &img, 2, 4, 4).unwrap();
    let narrow = Lut::from_map(&map, 3, 2, 2, 4).unwrap();
    assert_eq!(
        r.remap(&narrow, &yuyv, &mut [0u8; 18], 9).unwrap_err(),
        RemapError::Dimensions(DimensionError::YuyvTooNarrow)
    );
    assert!(
        Remapper::new(RemapOptions {
            threads: 0,
            ..RemapOptions::default()
        })
        .is_err()
    );
}

#[test]
fn simd_kernels_names_each_kernel_at_a_level_the_switch_allows() {
    let k = panoptes_remap::simd_kernels();
    let names: Vec<&str> = k.iter().map(|(n, _)| *n).collect();
    assert_eq!(
        names,
        [
            "remap.gray8",
            "remap.rgb8",
            "remap.rgba8",
            "remap.nv12",
            "remap.seam_nv12"
        ]
    );
    let top = panoptes_simd::selected();
    for (name, level) in &k {
        assert!(
            level.on_cpu() && *level <= top,
            "{name} at {level} above {top}"
        );
    }
    // The packed kernels run at the selected level (x86 AVX-512 needs VBMI and VNNI too).
    let rgb = k[1].1;
    let default = Remapper::new(RemapOptions::default()).unwrap();
    assert_eq!(default.simd_kernels(), rgb.name());
}
