//! Folders of frames as users leave them: symlink loops and second links to one folder,
//! file names that are not UTF-8, truncated JPEGs and image headers with absurd sizes. Each
//! is refused naming the file (or, with `--skip-bad`, an unreadable image is skipped), in
//! the listing every command shares (`data::list_images`), the loader and the watcher of
//! `--follow`.

use loopgan::data::{list_images, load_folder, probe, watch::Watch, LoadOptions};
use std::os::unix::ffi::OsStrExt;
use std::path::Path;
use std::time::Duration;

/// A tiny grey PNG at `path` (its folders made), value `v`.
fn png(path: &Path, v: u8) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    image::GrayImage::from_pixel(8, 4, image::Luma([v])).save(path).unwrap();
}

/// A 64×32 grey JPEG with a gradient (so its scan is not trivially short).
fn jpeg_bytes() -> Vec<u8> {
    let mut bytes = Vec::new();
    image::GrayImage::from_fn(64, 32, |x, y| image::Luma([(x * 4 + y * 3) as u8]))
        .write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Jpeg)
        .unwrap();
    bytes
}

/// `f()` on another thread, failing the test if it takes longer than 10 s (a listing that
/// follows a loop would never end).
fn within_10s<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(Duration::from_secs(10)).expect("did not finish in 10 s: a symlink loop followed forever?")
}

/// The message of `r`'s error, failing if it is `Ok`.
fn err<T: std::fmt::Debug>(r: loopgan::Result<T>) -> String {
    r.expect_err("an error").to_string()
}

fn assert_has(e: &str, want: &[&str]) {
    for w in want {
        assert!(e.contains(w), "lacks {w:?}: {e}");
    }
}

#[test]
fn a_symlink_loop_is_refused_naming_the_link_and_never_listed_forever() {
    let tmp = tempfile::tempdir().unwrap();
    // a folder of sections with a link to itself: 5 frames must not become 205
    let route = tmp.path().join("route");
    for k in 1..=5 {
        png(&route.join("sec").join(format!("{k}.png")), k);
    }
    assert_eq!(list_images(&route).unwrap().len(), 5);
    std::os::unix::fs::symlink(".", route.join("self")).unwrap();
    let r = route.clone();
    let e = err(within_10s(move || list_images(&r)));
    assert_has(&e, &["route/self", "symlink loop", "remove the link"]);
    // two links to the folder itself: 2^40 paths if followed
    let twice = tmp.path().join("twice");
    png(&twice.join("sec").join("1.png"), 1);
    std::os::unix::fs::symlink(".", twice.join("s1")).unwrap();
    std::os::unix::fs::symlink(".", twice.join("s2")).unwrap();
    let t = twice.clone();
    let e = err(within_10s(move || load_folder(&t, &LoadOptions::default())));
    assert_has(&e, &["twice/s1", "symlink loop"]);
    // the watcher of --follow lists as the loader does
    let t = twice.clone();
    let e = err(within_10s(move || Watch::new(&t, [1, 4, 8], false).poll().map(|a| a.len())));
    assert_has(&e, &["symlink loop"]);
    // a second link to one section would read its frames twice
    let dup = tmp.path().join("dup");
    png(&dup.join("a").join("1.png"), 1);
    std::os::unix::fs::symlink("a", dup.join("b")).unwrap();
    assert_has(&err(list_images(&dup)), &["dup/b", "already listed as", "dup/a"]);
    // a link to a folder elsewhere is a section like any other
    let linked = tmp.path().join("linked");
    std::fs::create_dir_all(&linked).unwrap();
    std::os::unix::fs::symlink(route.join("sec"), linked.join("sec")).unwrap();
    assert_eq!(list_images(&linked).unwrap().len(), 5);
}

#[test]
fn a_name_that_is_not_utf8_is_refused_naming_it_and_asking_to_rename() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("frames");
    png(&d.join("a.png"), 1);
    // two names that print alike once their invalid bytes are replaced
    for raw in [&b"k\xffl.png"[..], b"k\xfel.png"] {
        png(&d.join(std::ffi::OsStr::from_bytes(raw)), 2);
    }
    let e = err(list_images(&d));
    assert_has(&e, &["k\u{fffd}l.png", "not valid UTF-8", "rename"]);
    // in a section's name too
    let s = tmp.path().join("sections");
    png(&s.join(std::ffi::OsStr::from_bytes(b"s\xff")).join("1.png"), 1);
    assert_has(&err(list_images(&s)), &["s\u{fffd}", "not valid UTF-8"]);
    // other files are not frames, whatever their names
    let other = tmp.path().join("other");
    png(&other.join("a.png"), 1);
    std::fs::write(other.join(std::ffi::OsStr::from_bytes(b"notes\xff.txt")), "x").unwrap();
    assert_eq!(list_images(&other).unwrap().len(), 1);
}

#[test]
fn a_truncated_jpeg_is_an_unreadable_image_skipped_with_skip_bad() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("frames");
    std::fs::create_dir_all(&d).unwrap();
    let whole = jpeg_bytes();
    for k in 1..=3 {
        std::fs::write(d.join(format!("f{k}.jpg")), &whole).unwrap();
    }
    let opts = LoadOptions { size: None, ..Default::default() };
    let full = load_folder(&d, &opts).unwrap();
    assert_eq!(full.len(), 3);
    // cut at several points: inside the headers, inside the scan, just before the end marker
    for cut in [whole.len() / 10, whole.len() / 2, whole.len() - 2] {
        std::fs::write(d.join("f2.jpg"), &whole[..cut]).unwrap();
        let e = err(load_folder(&d, &opts));
        assert_has(&e, &["f2.jpg", "not a readable image", "--skip-bad"]);
        let set = load_folder(&d, &LoadOptions { skip_bad: true, ..opts.clone() }).unwrap();
        assert_eq!(
            (set.names.clone(), set.skipped.clone()),
            (vec!["f1.jpg".into(), "f3.jpg".into()], vec!["f2.jpg".into()])
        );
        assert_eq!(set.frame(1), full.frame(2), "the whole frames load as before");
        // probing the first frame is decoding it too
        std::fs::write(d.join("f1.jpg"), &whole[..cut]).unwrap();
        assert_has(&err(probe(&d, None, false)), &["f1.jpg", "not a readable image"]);
        assert!(probe(&d, None, true).is_ok(), "with --skip-bad the next readable frame is probed");
        std::fs::write(d.join("f1.jpg"), &whole).unwrap();
    }
    // a JPEG with bytes after its end marker (as some cameras write) is whole
    let mut trailing = whole.clone();
    trailing.extend_from_slice(&[0u8; 64]);
    std::fs::write(d.join("f2.jpg"), &trailing).unwrap();
    assert_eq!(load_folder(&d, &opts).unwrap().frame(1), full.frame(1));
}

/// A PNG whose header claims `w`×`h` pixels, with one tiny data chunk (the CRCs right).
fn png_claiming(w: u32, h: u32) -> Vec<u8> {
    fn chunk(out: &mut Vec<u8>, kind: &[u8], data: &[u8]) {
        out.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let body = [kind, data].concat();
        out.extend_from_slice(&body);
        out.extend_from_slice(&crc32(&body).to_be_bytes());
    }
    fn crc32(b: &[u8]) -> u32 {
        let mut c = 0xffff_ffffu32;
        for &x in b {
            c ^= u32::from(x);
            for _ in 0..8 {
                c = if c & 1 != 0 { 0xedb8_8320 ^ (c >> 1) } else { c >> 1 };
            }
        }
        !c
    }
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let ihdr = [&w.to_be_bytes()[..], &h.to_be_bytes(), &[8, 0, 0, 0, 0]].concat();
    chunk(&mut out, b"IHDR", &ihdr);
    chunk(&mut out, b"IDAT", &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01]);
    chunk(&mut out, b"IEND", &[]);
    out
}

#[test]
fn image_headers_with_absurd_sizes_are_unreadable_images_not_panics() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("frames");
    png(&d.join("a.png"), 1);
    for (w, h) in [(u32::MAX, u32::MAX), (1 << 31, 2), (100_000, 100_000), (0, 4)] {
        std::fs::write(d.join("b.png"), png_claiming(w, h)).unwrap();
        let r = std::panic::catch_unwind(|| load_folder(&d, &LoadOptions::default()));
        let e = err(r.unwrap_or_else(|_| panic!("{w}×{h}: panicked")));
        assert_has(&e, &["b.png", "not a readable image"]);
    }
    // a JPEG frame header (SOF0) claiming 65535×65535
    let mut j = jpeg_bytes();
    let sof = j.windows(2).position(|p| p == [0xff, 0xc0]).expect("a baseline JPEG");
    j[sof + 5..sof + 9].copy_from_slice(&[0xff, 0xff, 0xff, 0xff]);
    std::fs::remove_file(d.join("b.png")).unwrap();
    std::fs::write(d.join("c.jpg"), &j).unwrap();
    let r = std::panic::catch_unwind(|| load_folder(&d, &LoadOptions::default()));
    let e = err(r.unwrap_or_else(|_| panic!("SOF 65535×65535: panicked")));
    assert_has(&e, &["c.jpg", "not a readable image"]);
}
