//! Whether `g_ba` still translates the test queries ([`Collapse`]), for the report: the
//! spread and structure over all of them, and how many queries' translations keep little of
//! their own structure (a template painted over an input with little structure of its own —
//! tunnels, night — is what a generator falls back on where it cannot translate).

use super::Experiment;
use crate::data::{domain, Domain};
use crate::error::Result;
use crate::infer::{self, Direction};
use crate::nn::model::Gan;
use crate::place::collapse::{Collapse, COLLAPSED_SPREAD};
use crate::place::gan;

/// A query's translation keeps little of its structure below this correlation.
pub const LOW_STRUCTURE: f64 = 0.2;

/// The test queries' translations, measured.
#[derive(Clone, Debug, PartialEq)]
pub struct Health {
    pub collapse: Collapse,
    /// Queries whose translation's structure is below [`LOW_STRUCTURE`], of `queries`.
    pub low: usize,
    pub queries: usize,
}

impl Health {
    /// Of the experiment's chosen checkpoint on its test queries.
    pub fn of(e: &Experiment) -> Result<Health> {
        let mut g = Gan::load(&e.checkpoint(), e.train.backend)?.0;
        let test = Some(e.split.test);
        let queries = match &e.unaligned {
            None => gan::load_frame_pair(&e.train.b, &e.train.a, &g.config, test, e.train.skip_bad)?.0,
            // the queries alone: no motion filter, and the map is not needed
            Some(_) => domain::load(&e.train.b, g.config.image_shape(), test, e.train.skip_bad)?.0,
        };
        let translated = Domain { data: infer::translate_all(&mut g, Direction::BToA, &queries)?, ..queries.clone() };
        let collapse = Collapse::measure(&queries, &translated)?;
        let low = Collapse::structures(&queries, &translated)?.iter().filter(|&&s| s < LOW_STRUCTURE).count();
        Ok(Health { collapse, low, queries: queries.n })
    }

    /// One line for the terminal and the report.
    pub fn describe(&self) -> String {
        let c = self.collapse;
        format!(
            "translations of the test queries: spread {:.2} of the queries' (collapsed below {COLLAPSED_SPREAD}{}), \
             structure kept {:.2}; {} of {} queries' translations keep less than {LOW_STRUCTURE} of their structure",
            c.spread,
            if c.collapsed() { ": COLLAPSED, every query translated to much the same image" } else { "" },
            c.structure,
            self.low,
            self.queries
        )
    }
}
