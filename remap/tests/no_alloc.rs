//! `Remapper::remap` (and the blend path) must not allocate per frame, with or without threads.
//! A counting global allocator counts every allocation in the process (all threads) while the
//! calls run after a warm-up call. This file holds one test so nothing else runs meanwhile.
#![allow(clippy::unwrap_used)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use panoptes_remap::*;

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

#[allow(unsafe_code)]
// SAFETY: forwards to the system allocator unchanged; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn remap_does_not_allocate_after_warm_up() {
    let (sw, sh, ow, oh) = (256usize, 128usize, 320usize, 160usize);
    let map: Vec<[f32; 2]> = (0..ow * oh)
        .map(|i| {
            let (x, y) = ((i % ow) as f32, (i / ow) as f32);
            if i % 97 == 0 {
                [f32::NAN, 0.0]
            } else {
                [x * 0.79 + 0.3, y * 0.8 - 0.2]
            }
        })
        .collect();
    let lut = Lut::from_map(&map, ow, oh, sw, sh).unwrap();
    let rgb = vec![100u8; sw * sh * 4];
    let nv12 = vec![90u8; sw * sh * 3 / 2];
    let yuyv = vec![80u8; sw * sh * 2];
    let weights = vec![WEIGHT_ONE; ow * oh];
    let mut out = vec![0u8; ow * oh * 4];
    let mut acc = BlendAccumulator::new(ow, oh, 3).unwrap();
    // The counter works: a visible allocation is counted.
    let before = ALLOCS.load(Ordering::SeqCst);
    let probe = std::hint::black_box(vec![1u8; 10]);
    assert!(ALLOCS.load(Ordering::SeqCst) > before);
    drop(probe);
    for threads in [1, 2, 4] {
        for simd in [false, true] {
            let mut r = Remapper::new(RemapOptions {
                threads,
                simd,
                ..RemapOptions::default()
            })
            .unwrap();
            let sources = [
                SrcImage::packed(PixelFormat::Gray8, &rgb, sw, sh, sw).unwrap(),
                SrcImage::packed(PixelFormat::Rgb8, &rgb, sw, sh, sw * 3).unwrap(),
                SrcImage::packed(PixelFormat::Rgba8, &rgb, sw, sh, sw * 4).unwrap(),
                SrcImage::packed(PixelFormat::Yuyv, &yuyv, sw, sh, sw * 2).unwrap(),
                SrcImage::nv12_contiguous(&nv12, sw, sh, sw).unwrap(),
            ];
            let rgb_src = sources[1];
            let frame = |r: &mut Remapper, acc: &mut BlendAccumulator, out: &mut [u8]| {
                for s in &sources {
                    let stride = ow * s.format().output_bytes_per_pixel();
                    r.remap(&lut, s, out, stride).unwrap();
                }
                acc.clear();
                r.remap_weighted_accumulate(acc, &lut, &weights, &rgb_src, &[1.0, 0.9, 1.1])
                    .unwrap();
                r.remap_weighted_accumulate(acc, &lut, &weights, &sources[4], &[1.0, 1.0, 1.0])
                    .unwrap();
                acc.finish(out, ow * 3).unwrap();
            };
            frame(&mut r, &mut acc, &mut out); // warm-up (threads start, lazy statics)
            let before = ALLOCS.load(Ordering::SeqCst);
            for _ in 0..20 {
                frame(&mut r, &mut acc, &mut out);
            }
            let n = ALLOCS.load(Ordering::SeqCst) - before;
            assert_eq!(
                n, 0,
                "threads={threads} simd={simd}: {n} allocations in 20 frames"
            );
        }
    }
}
