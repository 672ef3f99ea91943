//! The synthetic two-season route: a procedurally generated railway line —
//! skyline, trees, poles, buildings, rock cuts, lakes, tunnels — rendered along the
//! track once per season from the same geometry, so frame i of `summer/` and of
//! `winter/` show the same place.
//!
//! What changes between seasons is what defeats raw pixels: palettes (green
//! ground and crowns against snow, bare deciduous trees, open water against ice),
//! light (sun from one side against overcast), weather that varies along the route
//! independently in each season (cloud shadows, fog, snowfall) and a small camera
//! jitter. What a person recognises stays: the skyline, the rock cuts beside the
//! track, the buildings, lakes, poles and tunnels — large, place-specific shapes, as
//! on the Nordland line, that a translation can keep.

use crate::error::{Error, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::path::Path;

/// What to render.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SynthConfig {
    pub frames: usize,
    pub width: usize,
    pub height: usize,
    /// 1 (grey) or 3 (RGB).
    pub channels: usize,
    pub seed: u64,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig { frames: 1000, width: 64, height: 32, channels: 1, seed: 1 }
    }
}

/// Metres of track between frames (Nordland's trimmed set keeps every 10th frame).
const STEP: f32 = 6.0;
const CAM_HEIGHT: f32 = 2.6;
const MAX_DIST: f32 = 160.0;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Conifer,
    Deciduous,
    Pole,
    Building,
}

#[derive(Clone, Copy, Debug)]
struct Object {
    kind: Kind,
    /// Position along the track and lateral offset (m; negative = left).
    s: f32,
    x: f32,
    width: f32,
    height: f32,
    /// Per-object colour variation in [0, 1].
    tint: f32,
}

/// A stretch of the route with something along one side of the track: a rock cut
/// (a wall `height` m high at lateral distance `x`) or a lake (water beyond `x`).
#[derive(Clone, Copy, Debug)]
struct Stretch {
    s0: f32,
    s1: f32,
    /// −1 left, +1 right.
    side: f32,
    x: f32,
    height: f32,
}

impl Stretch {
    fn contains(&self, s: f32) -> bool {
        s >= self.s0 && s < self.s1
    }
}

/// Stretches every `gap` metres on average, `len` long, on random sides.
fn stretches(
    rng: &mut ChaCha8Rng,
    length: f32,
    gap: std::ops::Range<f32>,
    len: std::ops::Range<f32>,
    x: std::ops::Range<f32>,
) -> Vec<Stretch> {
    let mut out = Vec::new();
    let mut s = rng.gen_range(gap.clone());
    while s < length {
        let l = rng.gen_range(len.clone());
        let side = if rng.gen_bool(0.5) { -1.0 } else { 1.0 };
        out.push(Stretch { s0: s, s1: s + l, side, x: rng.gen_range(x.clone()), height: rng.gen_range(4.0f32..9.0) });
        s += l + rng.gen_range(gap.clone());
    }
    out
}

/// The geometry shared by both seasons.
struct World {
    objects: Vec<Object>,
    tunnels: Vec<(f32, f32)>,
    /// Rock cuts: the large, place-specific walls beside the track (as on Nordland).
    cuts: Vec<Stretch>,
    /// Lakes: open water (summer) or ice (winter) beside the track.
    lakes: Vec<Stretch>,
    /// Skyline value noise: heights at integer lattice points of the azimuth coordinate.
    ridge: Vec<f32>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Season {
    Summer,
    Winter,
}

/// Smooth 1-D value noise on a lattice `v`, periodic.
fn noise(v: &[f32], t: f32) -> f32 {
    let n = v.len() as f32;
    let t = t.rem_euclid(n);
    let i = t.floor() as usize;
    let f = t - t.floor();
    let f = f * f * (3.0 - 2.0 * f);
    v[i % v.len()] * (1.0 - f) + v[(i + 1) % v.len()] * f
}

fn lattice(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.gen_range(0.0f32..1.0)).collect()
}

impl World {
    fn new(cfg: &SynthConfig) -> World {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let length = cfg.frames as f32 * STEP + MAX_DIST + 50.0;
        let mut objects = Vec::new();
        // forest density varies along the route: clearings, fields, dense stretches
        let density = lattice(&mut rng, (length / 80.0) as usize + 2);
        let mut s = 0.0;
        while s < length {
            s += rng.gen_range(2.0f32..9.0);
            let d = noise(&density, s / 80.0);
            if rng.gen_range(0.0f32..1.0) > d * 1.3 {
                continue;
            }
            let side = if rng.gen_bool(0.5) { -1.0 } else { 1.0 };
            let kind = if rng.gen_bool(0.6) { Kind::Conifer } else { Kind::Deciduous };
            objects.push(Object {
                kind,
                s,
                x: side * rng.gen_range(4.5f32..28.0),
                width: rng.gen_range(3.0f32..7.0),
                height: rng.gen_range(6.0f32..18.0),
                tint: rng.gen_range(0.0f32..1.0),
            });
        }
        let mut s = 20.0;
        while s < length {
            objects.push(Object { kind: Kind::Pole, s, x: 3.2, width: 0.35, height: 8.0, tint: 0.0 });
            s += rng.gen_range(45.0f32..60.0);
        }
        let mut s = 40.0;
        while s < length {
            s += rng.gen_range(60.0f32..400.0);
            let side = if rng.gen_bool(0.5) { -1.0 } else { 1.0 };
            objects.push(Object {
                kind: Kind::Building,
                s,
                x: side * rng.gen_range(9.0f32..22.0),
                width: rng.gen_range(6.0f32..16.0),
                height: rng.gen_range(4.0f32..10.0),
                tint: rng.gen_range(0.0f32..1.0),
            });
        }
        let mut tunnels = Vec::new();
        let mut s = 300.0;
        while s < length {
            s += rng.gen_range(600.0f32..2500.0);
            let len = rng.gen_range(40.0f32..160.0);
            tunnels.push((s, s + len));
            s += len;
        }
        objects.retain(|o| !tunnels.iter().any(|&(a, b)| o.s > a - 10.0 && o.s < b + 10.0));
        let cuts = stretches(&mut rng, length, 150.0..600.0, 40.0..150.0, 4.0..7.0);
        let lakes = stretches(&mut rng, length, 300.0..900.0, 100.0..300.0, 6.0..15.0);
        // nothing stands inside a rock wall or on a lake
        objects.retain(|o| {
            o.kind == Kind::Pole
                || !cuts.iter().chain(&lakes).any(|c| c.contains(o.s) && o.x * c.side > 0.0 && o.x.abs() > c.x - 1.0)
        });
        objects.sort_by(|a, b| a.s.total_cmp(&b.s));
        World { objects, tunnels, cuts, lakes, ridge: lattice(&mut rng, 4096) }
    }

    fn tunnel_at(&self, s: f32) -> Option<(f32, f32)> {
        self.tunnels.iter().copied().find(|&(a, b)| s >= a && s < b)
    }
}

/// Per-season look: RGB palettes and weather lattices (independent per season).
struct Look {
    season: Season,
    sky: [f32; 3],
    sky_top: [f32; 3],
    mountain: [f32; 3],
    snow_line: f32,
    ground: [f32; 3],
    crown: [f32; 3],
    trunk: [f32; 3],
    /// Light from the left (summer sun) as a brightness difference across objects.
    side_light: f32,
    weather: Vec<f32>,
    weather2: Vec<f32>,
}

impl Look {
    fn new(season: Season, seed: u64) -> Look {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ if season == Season::Summer { 0x5u64 } else { 0xA11CE });
        let (weather, weather2) = (lattice(&mut rng, 4096), lattice(&mut rng, 4096));
        match season {
            Season::Summer => Look {
                season,
                sky: [175.0, 200.0, 230.0],
                sky_top: [110.0, 150.0, 210.0],
                mountain: [95.0, 110.0, 125.0],
                snow_line: 0.85,
                ground: [85.0, 125.0, 55.0],
                crown: [40.0, 85.0, 35.0],
                trunk: [80.0, 60.0, 40.0],
                side_light: 0.35,
                weather,
                weather2,
            },
            Season::Winter => Look {
                season,
                sky: [205.0, 208.0, 212.0],
                sky_top: [170.0, 175.0, 185.0],
                mountain: [120.0, 125.0, 135.0],
                snow_line: 0.55,
                ground: [225.0, 228.0, 235.0],
                crown: [45.0, 55.0, 50.0],
                trunk: [60.0, 55.0, 50.0],
                side_light: 0.05,
                weather,
                weather2,
            },
        }
    }
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

fn scale(a: [f32; 3], k: f32) -> [f32; 3] {
    [a[0] * k, a[1] * k, a[2] * k]
}

/// Small hash noise in [0, 1) for textures, stable per (world position, pixel).
fn hash(a: u32, b: u32, c: u32) -> f32 {
    let mut h = a.wrapping_mul(0x9E37_79B1) ^ b.wrapping_mul(0x85EB_CA77) ^ c.wrapping_mul(0xC2B2_AE3D);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    (h & 0xFFFF) as f32 / 65536.0
}

/// Renders frame `i` of one season as RGB rows `[h][w][3]` in 0–255.
fn render(world: &World, look: &Look, cfg: &SynthConfig, i: usize) -> Vec<[f32; 3]> {
    let (w, h) = (cfg.width, cfg.height);
    let (wf, hf) = (w as f32, h as f32);
    let s = i as f32 * STEP;
    let mut jr =
        ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_mul(31).wrapping_add(i as u64) ^ (look.season as u64 * 977));
    // camera jitter: lateral shift and pitch, a few per cent of the frame
    let jx = jr.gen_range(-0.04f32..0.04) * wf;
    let jy = jr.gen_range(-0.03f32..0.03) * hf;
    let focal = 0.9 * wf;
    let horizon = 0.42 * hf + jy;
    let light = 0.8 + 0.4 * noise(&look.weather, s / 150.0);
    let fog = match look.season {
        Season::Summer => 0.15 * noise(&look.weather2, s / 200.0),
        Season::Winter => 0.15 + 0.6 * noise(&look.weather2, s / 120.0),
    };
    // a cloud shadow / snow squall band: a brightness ramp across the frame that drifts
    let band_pos = noise(&look.weather, s / 90.0 + 1000.0) * 2.0 - 0.5;
    let band_amp = 0.35 * noise(&look.weather2, s / 70.0 + 2000.0);
    let mut img = vec![[0.0f32; 3]; w * h];

    if let Some((_, end)) = world.tunnel_at(s) {
        // inside a tunnel: dark walls, the exit a bright rectangle that grows as it nears
        let d = (end - s).max(1.0);
        let half_w = (focal * 2.5 / d).min(wf);
        let half_h = (focal * 3.0 / d).min(hf);
        let (cx, cy) = (wf / 2.0 + jx, horizon);
        for y in 0..h {
            for x in 0..w {
                let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                let inside = (px - cx).abs() < half_w && py > cy - half_h && py < cy + 0.5 * half_h;
                let wall = 18.0 + 10.0 * hash(x as u32, y as u32, (s / 3.0) as u32);
                img[y * w + x] = if inside { scale(look.sky, light) } else { [wall, wall, wall * 0.95] };
            }
        }
        return img;
    }

    // sky, skyline, ground
    for y in 0..h {
        for x in 0..w {
            let (px, py) = (x as f32 + 0.5 - jx, y as f32 + 0.5);
            let theta = (px - wf / 2.0) / focal;
            let u = s / 400.0 + theta * 6.0;
            let ridge = (noise(&world.ridge, u) * 0.7 + noise(&world.ridge, u * 3.1 + 500.0) * 0.3) * 0.45 * hf;
            let c = if py < horizon - ridge {
                mix(look.sky_top, look.sky, (py / horizon).clamp(0.0, 1.0))
            } else if py < horizon {
                let height = (horizon - py) / ridge.max(1e-3);
                let snow = if height > look.snow_line { 1.0 } else { 0.0 };
                let rock = hash((u * 40.0) as u32, y as u32, 7) * 20.0;
                mix(look.mountain, [235.0, 238.0, 242.0], snow * 0.8).map(|v| v - rock)
            } else {
                let depth = (py - horizon).max(0.5) / (hf - horizon);
                let tex = match look.season {
                    // grass: world-anchored texture that streams towards the camera
                    Season::Summer => 10.0 * hash(x as u32, ((s / STEP) as u32).wrapping_add(y as u32 * 3), 1) - 5.0,
                    Season::Winter => 8.0 * hash(x as u32, y as u32, (s / STEP) as u32) - 4.0,
                };
                // the ground point under this pixel: distance ahead and lateral offset
                let d = focal * CAM_HEIGHT / (py - horizon).max(0.5);
                let lateral = (px - wf / 2.0) * d / focal;
                let lake = world.lakes.iter().find(|l| l.contains(s + d) && lateral * l.side > l.x);
                match (lake, look.season) {
                    (Some(_), Season::Summer) => {
                        [55.0, 70.0, 88.0].map(|v| v + 6.0 * hash(x as u32, y as u32, (s / STEP) as u32))
                    }
                    (Some(_), Season::Winter) => [172.0, 182.0, 194.0],
                    (None, _) => scale(look.ground, 0.8 + 0.3 * depth).map(|v| v + tex),
                }
            };
            img[y * w + x] = c;
        }
    }
    // rails: two lines converging to the vanishing point
    let rail = match look.season {
        Season::Summer => [70.0, 65.0, 60.0],
        Season::Winter => [120.0, 120.0, 125.0],
    };
    for y in 0..h {
        let py = y as f32 + 0.5;
        if py <= horizon {
            continue;
        }
        let d = focal * CAM_HEIGHT / (py - horizon);
        for gauge in [-0.75f32, 0.75] {
            let px = wf / 2.0 + jx + focal * gauge / d;
            let x = px.floor() as isize;
            if x >= 0 && (x as usize) < w {
                img[y * w + x as usize] = rail;
            }
        }
    }
    // objects, far to near
    let first = world.objects.partition_point(|o| o.s < s + 2.0);
    let last = world.objects.partition_point(|o| o.s < s + MAX_DIST);
    for o in world.objects[first..last].iter().rev() {
        let d = o.s - s;
        let cx = wf / 2.0 + jx + focal * o.x / d;
        let half = 0.5 * focal * o.width / d;
        if cx + half < 0.0 || cx - half > wf {
            continue;
        }
        let base = horizon + focal * CAM_HEIGHT / d;
        let top = horizon + focal * (CAM_HEIGHT - o.height) / d;
        let haze = (fog * d / MAX_DIST * 1.6).min(0.9);
        let x0 = (cx - half).floor().max(0.0) as usize;
        let x1 = ((cx + half).ceil().max(0.0) as usize).min(w);
        let y0 = top.floor().max(0.0) as usize;
        let y1 = (base.ceil().max(0.0) as usize).min(h);
        for y in y0..y1 {
            let py = y as f32 + 0.5;
            let v = (py - top) / (base - top).max(1e-3); // 0 at the top, 1 at the base
            for x in x0..x1 {
                let px = x as f32 + 0.5;
                let hx = (px - cx) / half.max(1e-3); // −1 left edge, +1 right edge
                let lit = 1.0 + look.side_light * (-hx * 0.5);
                let c = match o.kind {
                    Kind::Pole => (hx.abs() < 1.0).then_some([50.0, 50.0, 55.0]),
                    Kind::Building => {
                        let wall = mix([150.0, 40.0, 35.0], [210.0, 200.0, 170.0], o.tint);
                        let roof_line = 0.3;
                        if v < roof_line {
                            let roof_half = (v / roof_line) * 1.1;
                            (hx.abs() < roof_half).then_some(match look.season {
                                Season::Summer => [70.0, 60.0, 60.0],
                                Season::Winter => [235.0, 236.0, 240.0],
                            })
                        } else {
                            let window = ((hx * 3.0).rem_euclid(1.0) - 0.5).abs() < 0.15 && (v - 0.55).abs() < 0.1;
                            Some(if window { [40.0, 45.0, 60.0] } else { scale(wall, lit) })
                        }
                    }
                    Kind::Conifer => {
                        let trunk = v > 0.85 && hx.abs() < 0.15;
                        let crown = v <= 0.85 && hx.abs() < v / 0.85;
                        if trunk {
                            Some(look.trunk)
                        } else if crown {
                            let c = mix(look.crown, [40.0, 70.0, 30.0], o.tint * 0.5);
                            let snowy =
                                look.season == Season::Winter && hash(x as u32, y as u32, (o.s * 10.0) as u32) < 0.35;
                            Some(if snowy { [220.0, 222.0, 228.0] } else { scale(c, lit) })
                        } else {
                            None
                        }
                    }
                    Kind::Deciduous => {
                        let trunk = v > 0.5 && hx.abs() < 0.12;
                        let (dy, dx) = ((v - 0.3) / 0.3, hx);
                        let crown = dx * dx + dy * dy < 1.0;
                        match look.season {
                            Season::Summer if crown => {
                                Some(scale(mix([60.0, 110.0, 40.0], [110.0, 140.0, 50.0], o.tint), lit))
                            }
                            // bare branches: sparse dark strokes where the crown was
                            Season::Winter if crown => {
                                (hash(x as u32, y as u32, (o.s * 7.0) as u32) < 0.3).then_some([70.0, 62.0, 55.0])
                            }
                            _ if trunk => Some(look.trunk),
                            _ => None,
                        }
                    }
                };
                if let Some(c) = c {
                    img[y * w + x] = mix(c, look.sky, haze);
                }
            }
        }
    }
    // rock cuts, nearer than everything on their side
    for x in 0..w {
        let off = x as f32 + 0.5 - (wf / 2.0 + jx);
        for c in &world.cuts {
            if off * c.side <= 0.0 {
                continue;
            }
            let d = focal * c.x / off.abs();
            if d < 1.0 || !c.contains(s + d) {
                continue;
            }
            let base = horizon + focal * CAM_HEIGHT / d;
            let top = horizon + focal * (CAM_HEIGHT - c.height) / d;
            let haze = (fog * d / MAX_DIST * 1.6).min(0.9);
            let y0 = top.floor().max(0.0) as usize;
            let y1 = (base.ceil().max(0.0) as usize).min(h);
            for y in y0..y1 {
                let v = (y as f32 + 0.5 - top) / (base - top).max(1e-3);
                // rock strata anchored to the world: the same face in both seasons
                let grain = hash(((s + d) * 2.0) as u32, (v * 6.0) as u32, 3);
                let col = match look.season {
                    Season::Summer if v < 0.15 => [70.0, 100.0, 50.0],
                    Season::Summer => [110.0, 104.0, 96.0].map(|k| k - 30.0 * grain),
                    Season::Winter if v < 0.25 || grain > 0.8 => [225.0, 228.0, 235.0],
                    Season::Winter => [95.0, 97.0, 104.0].map(|k| k - 30.0 * grain),
                };
                img[y * w + x] = mix(col, look.sky, haze);
            }
        }
    }
    // light, the drifting band, snowfall
    for y in 0..h {
        for x in 0..w {
            let t = x as f32 / wf - band_pos;
            let band = 1.0 - band_amp * (-(t * t) * 8.0).exp();
            let mut c = scale(img[y * w + x], light * band);
            if look.season == Season::Winter && hash(x as u32, y as u32, i as u32 ^ 0xBEEF) < 0.01 * fog {
                c = [245.0, 245.0, 248.0];
            }
            img[y * w + x] = c;
        }
    }
    img
}

/// Frames `[N, C, H, W]` in 0–255 for one season.
fn season_frames(world: &World, look: &Look, cfg: &SynthConfig) -> Vec<f32> {
    let plane = cfg.width * cfg.height;
    let mut out = vec![0.0f32; cfg.frames * cfg.channels * plane];
    out.par_chunks_mut(cfg.channels * plane).enumerate().for_each(|(i, frame)| {
        let rgb = render(world, look, cfg, i);
        for (p, c) in rgb.iter().enumerate() {
            let c = c.map(|v| v.clamp(0.0, 255.0).round());
            if cfg.channels == 1 {
                frame[p] = (0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2]).round();
            } else {
                for k in 0..3 {
                    frame[k * plane + p] = c[k];
                }
            }
        }
    });
    out
}

fn check(cfg: &SynthConfig) -> Result<()> {
    if cfg.frames == 0 || cfg.width < 8 || cfg.height < 8 {
        return Err(Error::Invalid(format!(
            "synth needs at least 1 frame of at least 8×8 pixels, got {} frames of {}×{}",
            cfg.frames, cfg.width, cfg.height
        )));
    }
    if ![1, 3].contains(&cfg.channels) {
        return Err(Error::Invalid(format!("synth channels must be 1 or 3, got {}", cfg.channels)));
    }
    if cfg.width > 4096 || cfg.height > 4096 || cfg.frames > 1_000_000 {
        return Err(Error::Invalid(format!(
            "synth renders at most 1 000 000 frames of at most 4096×4096 pixels, got {} frames of {}×{}; \
             give a smaller --frames or --size",
            cfg.frames, cfg.width, cfg.height
        )));
    }
    Ok(())
}

/// Both seasons' frames, `[N, C, H, W]` in 0–255, frame-aligned: (summer, winter).
pub fn generate(cfg: &SynthConfig) -> Result<(Vec<f32>, Vec<f32>)> {
    check(cfg)?;
    let world = World::new(cfg);
    let summer = season_frames(&world, &Look::new(Season::Summer, cfg.seed), cfg);
    let winter = season_frames(&world, &Look::new(Season::Winter, cfg.seed), cfg);
    Ok((summer, winter))
}

/// The file name of frame `i` (0-based), as in Nordland's trimmed set.
pub fn frame_name(i: usize) -> String {
    format!("images-{:05}.png", i + 1)
}

/// Writes `out/summer/images-NNNNN.png` and `out/winter/…` (frame i of both is the same place).
pub fn write(cfg: &SynthConfig, out: &Path) -> Result<()> {
    let (summer, winter) = generate(cfg)?;
    for (name, frames) in [("summer", &summer), ("winter", &winter)] {
        let dir = out.join(name);
        std::fs::create_dir_all(&dir)
            .map_err(|e| Error::File { path: dir.display().to_string(), msg: format!("cannot create: {e}") })?;
        let len = cfg.channels * cfg.width * cfg.height;
        frames.par_chunks(len).enumerate().try_for_each(|(i, f)| {
            super::image_io::save_png(&dir.join(frame_name(i)), f, cfg.channels, cfg.height, cfg.width)
        })?;
    }
    Ok(())
}
