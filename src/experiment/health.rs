//! Whether `g_ba` still translates the test queries ([`Collapse`]), for the report: the
//! spread and structure over all of them, how many queries' translations keep little of
//! their own structure, and how many flat queries (black, dark tunnels: no structure to keep)
//! were painted over with a scene rather than kept flat — a template is what a generator
//! falls back on where it cannot translate.

use crate::data::Domain;
use crate::error::Result;
use crate::place::collapse::{Collapse, COLLAPSED_SPREAD, FLAT_CONTRAST};

/// A query's translation keeps little of its structure below this correlation.
pub const LOW_STRUCTURE: f64 = 0.2;

/// The test queries' translations, measured.
#[derive(Clone, Debug, PartialEq)]
pub struct Health {
    pub collapse: Collapse,
    /// Queries with structure (not flat) whose translation's structure is below
    /// [`LOW_STRUCTURE`], of `queries − flat`.
    pub low: usize,
    /// Flat queries: patch contrast below [`FLAT_CONTRAST`].
    pub flat: usize,
    /// Flat queries whose translation is not flat ([`Collapse::contrasts`]), of `flat`.
    pub painted: usize,
    pub queries: usize,
}

impl Health {
    /// Of `queries` and their `translated` frames (the same shape).
    pub fn measure(queries: &Domain, translated: &Domain) -> Result<Health> {
        let (collapse, structures) = Collapse::measure_each(queries, translated)?;
        let (cq, ct) = (Collapse::contrasts(queries), Collapse::contrasts(translated));
        let (mut low, mut flat, mut painted) = (0, 0, 0);
        for ((s, q), t) in structures.iter().zip(&cq).zip(&ct) {
            if *q < FLAT_CONTRAST {
                flat += 1;
                painted += (*t >= FLAT_CONTRAST) as usize;
            } else {
                low += (*s < LOW_STRUCTURE) as usize;
            }
        }
        Ok(Health { collapse, low, flat, painted, queries: queries.n })
    }

    /// One line for the terminal and the report.
    pub fn describe(&self) -> String {
        let c = self.collapse;
        let flat = match self.flat {
            0 => String::new(),
            n => format!(
                "; {n} flat (patch contrast below {FLAT_CONTRAST} grey levels: black, dark tunnels), {} of them \
                 painted over with a scene rather than kept flat",
                self.painted
            ),
        };
        format!(
            "translations of the test queries: spread {:.2} of the queries' (collapsed below {COLLAPSED_SPREAD}{}), \
             structure kept {:.2}; {} of {} queries with structure keep less than {LOW_STRUCTURE} of it{flat}",
            c.spread,
            if c.collapsed() { ": COLLAPSED, every query translated to much the same image" } else { "" },
            c.structure,
            self.low,
            self.queries - self.flat,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Frames `[1, 16, 24]`: `n` with structure (a pattern per frame, ±0.5) after `flat` flat
    /// ones (a constant grey with ±0.005 of noise: under a grey level of contrast).
    fn frames(flat: usize, n: usize) -> Domain {
        let len = 16 * 24;
        let data = (0..(flat + n) * len)
            .map(|i| {
                let (f, p) = (i / len, i % len);
                let h = ((p * 2654435761) ^ (f * 40503)) % 1000;
                if f < flat {
                    -0.5 + h as f32 / 1000.0 * 0.01
                } else {
                    h as f32 / 1000.0 - 0.5
                }
            })
            .collect();
        Domain { data, n: flat + n, shape: [1, 16, 24] }
    }

    /// Flat queries are counted apart: kept flat they are not painted (whatever their
    /// structure correlation, which is noise), given a scene they are; queries with
    /// structure translated to a template keep little of it.
    #[test]
    fn flat_queries_are_counted_apart_and_a_scene_over_them_is_painted() {
        let q = frames(2, 6);
        let same = Health::measure(&q, &q).unwrap();
        assert_eq!((same.low, same.flat, same.painted, same.queries), (0, 2, 0, 8), "{same:?}");
        // the flat frames get the last frame's scene, the others one template
        let scene = frames(0, 9);
        let len = 16 * 24;
        let template = &scene.data[8 * len..];
        let painted = Domain { data: template.repeat(8), ..q.clone() };
        let h = Health::measure(&q, &painted).unwrap();
        assert_eq!((h.low, h.flat, h.painted), (6, 2, 2), "{h:?}");
        assert!(h.describe().contains("6 of 6 queries with structure") && h.describe().contains("2 of them painted"));
        let c = Collapse::contrasts(&q);
        assert!(c[..2].iter().all(|&v| v < 1.0) && c[2..].iter().all(|&v| v > FLAT_CONTRAST), "{c:?}");
        // no flat query: the line says nothing of them
        let none = Health::measure(&frames(0, 3), &frames(0, 3)).unwrap();
        assert!(!none.describe().contains("flat"), "{}", none.describe());
    }
}
