//! Whether a JPEG file is whole. The decoder fills a scan cut off part way with grey and
//! reports success, so a truncated file would pass as a frame; a JPEG is whole when its
//! segments and scans lead, in order, to the end-of-image marker.

/// `Ok` when the JPEG `bytes` reach their end-of-image marker (`FF D9`) through their marker
/// segments and entropy-coded scans (progressive files have several); an `Err` says where
/// they stop. Bytes after the marker (some cameras append data) are allowed; stray bytes
/// between segments are passed over, as the decoder passes over them.
pub fn check_complete(bytes: &[u8]) -> Result<(), String> {
    let truncated = "the JPEG ends before its end-of-image marker: the file is truncated (cut off while it was \
                     written or copied)";
    if !bytes.starts_with(&[0xff, 0xd8]) {
        return Err("no JPEG start-of-image marker".into());
    }
    let mut pos = 2;
    loop {
        // the next marker: FF (fill bytes FF FF … allowed) then its code
        while bytes.get(pos).is_some_and(|&b| b != 0xff) {
            pos += 1;
        }
        while bytes.get(pos) == Some(&0xff) {
            pos += 1;
        }
        let Some(&code) = bytes.get(pos) else { return Err(truncated.into()) };
        pos += 1;
        match code {
            0xd9 => return Ok(()),
            // markers without a length: restart markers, TEM, a repeated SOI
            0x01 | 0xd0..=0xd8 => {}
            _ => {
                let len = match bytes.get(pos..pos + 2) {
                    Some(l) => usize::from(u16::from_be_bytes([l[0], l[1]])),
                    None => return Err(truncated.into()),
                };
                if len < 2 {
                    return Err(format!("a JPEG segment (marker FF {code:02X}) of length {len} is damaged"));
                }
                pos += len;
                if pos > bytes.len() {
                    return Err(truncated.into());
                }
                if code == 0xda {
                    pos = scan_end(bytes, pos).ok_or(truncated)?;
                }
            }
        }
    }
}

/// Where the entropy-coded data starting at `pos` ends: the `FF` of the next marker (not a
/// stuffed `FF 00`, a restart marker or fill); `None` if the bytes end first.
fn scan_end(bytes: &[u8], mut pos: usize) -> Option<usize> {
    loop {
        pos += bytes.get(pos..)?.iter().position(|&b| b == 0xff)?;
        let mut next = pos + 1;
        while bytes.get(next) == Some(&0xff) {
            next += 1;
        }
        match *bytes.get(next)? {
            0x00 | 0xd0..=0xd7 => pos = next + 1,
            _ => return Some(next - 1),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jpeg(progressive_like_size: u32) -> Vec<u8> {
        let mut bytes = Vec::new();
        image::RgbImage::from_fn(progressive_like_size, 24, |x, y| image::Rgb([(x * 7) as u8, (y * 9) as u8, 3]))
            .write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Jpeg)
            .unwrap();
        bytes
    }

    #[test]
    fn a_whole_jpeg_passes_and_every_cut_of_it_fails() {
        let whole = jpeg(40);
        check_complete(&whole).unwrap();
        let mut trailing = whole.clone();
        trailing.extend_from_slice(b"camera data");
        check_complete(&trailing).unwrap();
        for cut in [2, 3, 10, whole.len() / 2, whole.len() - 2, whole.len() - 1] {
            let e = check_complete(&whole[..cut]).expect_err(&format!("cut at {cut} of {}", whole.len()));
            assert!(e.contains("truncated"), "{e}");
        }
        assert!(check_complete(b"\x89PNG").is_err());
    }
}
