//! Arbitrary bytes as an LZ4 block and as LZ4 frames (`panoptes_codec::lz4`): never panics;
//! a block that decodes gives lz4_flex's output, with an exact output buffer (the checked
//! tail only) and with slack (the wide-copy fast path); a window start taken from the first
//! byte puts part of the buffer before the block as dictionary (linked blocks); frames that
//! decode start with lz4_flex's frame decoder's output (all of it but after an empty block).
#![no_main]

use std::io::Read;

use libfuzzer_sys::fuzz_target;
use panoptes_codec::lz4::{BLOCK_SLACK, decode_block, decode_frames};

fuzz_target!(|data: &[u8]| {
    let Some((&head, block)) = data.split_first() else {
        return;
    };
    let limit = 1 << 16;
    let mut slack = vec![0u8; limit + BLOCK_SLACK];
    let mut exact = vec![0u8; limit];
    let a = decode_block(block, &mut slack, 0, 0, limit);
    let b = decode_block(block, &mut exact, 0, 0, limit);
    assert_eq!(a.is_ok(), b.is_ok(), "slack and exact buffers disagree");
    if let (Ok(n), Ok(m)) = (a, b) {
        assert_eq!(n, m);
        assert_eq!(&slack[..n], &exact[..n]);
        let flex =
            lz4_flex::block::decompress(block, limit).expect("lz4_flex fails where we decode");
        assert_eq!(&slack[..n], &flex[..]);
    }
    // With a dictionary of `head` bytes before the block.
    let dict: Vec<u8> = (0..usize::from(head)).map(|i| (i * 31) as u8).collect();
    let mut out = vec![0u8; dict.len() + limit + BLOCK_SLACK];
    out[..dict.len()].copy_from_slice(&dict);
    if let Ok(n) = decode_block(block, &mut out, dict.len(), 0, dict.len() + limit) {
        let mut flex = vec![0u8; limit];
        let m = lz4_flex::block::decompress_into_with_dict(block, &mut flex, &dict)
            .expect("lz4_flex fails where we decode with a dictionary");
        assert_eq!(&out[dict.len()..n], &flex[..m]);
    }
    let mut dst = Vec::new();
    if let Ok(n) = decode_frames(data, &mut dst, 1 << 24) {
        // lz4_flex's `FrameDecoder::read` returns 0 (end of file) for a block that decodes
        // to nothing, so its output can stop early: it must be a prefix of ours.
        let mut flex = Vec::new();
        if lz4_flex::frame::FrameDecoder::new(data)
            .read_to_end(&mut flex)
            .is_ok()
        {
            assert!(dst[..n].starts_with(&flex), "frames decode unlike lz4_flex");
        }
    }
});
