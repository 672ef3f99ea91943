//! The synthetic route: deterministic, frame-aligned, any size and channel count,
//! and hard for raw pixels while the same place stays the same place.

use loopgan::data::synth::{generate, write, SynthConfig};

/// Raw-pixel cosine nearest neighbour, R@1 with ±`tol` frames.
fn raw_pixel_recall(q: &[f32], r: &[f32], n: usize, tol: usize) -> f64 {
    let len = q.len() / n;
    let norm = |v: &[f32]| v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    let rn: Vec<f64> = (0..n).map(|j| norm(&r[j * len..][..len])).collect();
    let mut hits = 0;
    for i in 0..n {
        let qi = &q[i * len..][..len];
        let qn = norm(qi);
        let best = (0..n)
            .map(|j| {
                let dot: f64 = qi.iter().zip(&r[j * len..][..len]).map(|(a, b)| *a as f64 * *b as f64).sum();
                (j, dot / (qn * rn[j]).max(1e-12))
            })
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap()
            .0;
        hits += (best.abs_diff(i) <= tol) as usize;
    }
    hits as f64 / n as f64
}

#[test]
fn raw_pixels_rarely_find_the_same_place() {
    let cfg = SynthConfig { frames: 500, ..Default::default() };
    let (summer, winter) = generate(&cfg).unwrap();
    let r1 = raw_pixel_recall(&winter, &summer, 500, 1);
    eprintln!("raw-pixel R@1 (±1 frame) on 500 synthetic frames: {r1:.3}");
    assert!(r1 < 0.3, "raw pixels match too easily: R@1 {r1}");
    // the same season matches itself: frames are distinct places, not noise
    let same = raw_pixel_recall(&summer, &summer, 500, 0);
    assert!(same > 0.99, "summer vs summer R@1 {same}");
}

#[test]
fn deterministic_aligned_any_size_and_channels() {
    let cfg = SynthConfig { frames: 12, width: 48, height: 32, channels: 3, seed: 7 };
    let (s1, w1) = generate(&cfg).unwrap();
    let (s2, w2) = generate(&cfg).unwrap();
    assert_eq!(s1, s2);
    assert_eq!(w1, w2);
    assert_eq!(s1.len(), 12 * 3 * 48 * 32);
    assert!(s1.iter().chain(&w1).all(|v| (0.0..=255.0).contains(v) && v.fract() == 0.0));
    let (s3, _) = generate(&SynthConfig { seed: 8, ..cfg }).unwrap();
    assert_ne!(s1, s3, "another seed, another route");
    // colour frames are colour: the channels differ
    let plane = 48 * 32;
    assert!((0..plane).any(|p| s1[p] != s1[plane + p]));
    for bad in [SynthConfig { channels: 2, ..cfg }, SynthConfig { frames: 0, ..cfg }, SynthConfig { width: 4, ..cfg }] {
        assert!(generate(&bad).is_err());
    }
}

#[test]
fn writes_frame_aligned_png_folders() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = SynthConfig { frames: 5, width: 32, height: 16, channels: 1, seed: 3 };
    write(&cfg, dir.path()).unwrap();
    for season in ["summer", "winter"] {
        let mut names: Vec<String> = std::fs::read_dir(dir.path().join(season))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, (1..=5).map(|i| format!("images-{i:05}.png")).collect::<Vec<_>>());
        let img = image::open(dir.path().join(season).join("images-00003.png")).unwrap();
        assert_eq!((img.width(), img.height()), (32, 16));
        assert!(matches!(img, image::DynamicImage::ImageLuma8(_)));
    }
}
