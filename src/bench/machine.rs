//! What else the machine did while a benchmark ran: the CPU time the hypervisor gave to
//! other guests (steal) and the time other processes used, from Linux's `/proc/stat`.
//!
//! On a shared virtual machine a slow figure is often the machine's, not the code's: a
//! vCPU that the hypervisor takes away stalls the other thread at the next join. A run
//! that reports both shares says how far its figures can be trusted, and two runs can be
//! compared knowing whether the machine was the same.

use serde::Serialize;

/// The shares of the CPUs' time, over a whole run, that did not go to it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MachineShare {
    /// Taken by the hypervisor for other guests (`/proc/stat`'s steal), 0..1.
    pub steal: f64,
    /// Used by other processes of this machine (busy time less this process's), 0..1.
    pub others: f64,
}

/// One reading of `/proc/stat`'s `cpu` line (all CPUs), in clock ticks, and of this
/// process's CPU time, in ticks too.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reading {
    /// user + nice + system + irq + softirq.
    busy: u64,
    steal: u64,
    /// Every state, idle and iowait included.
    total: u64,
    /// This process's CPU time (every thread), in the same ticks.
    own: f64,
}

/// Clock ticks per second of `/proc/stat` (`USER_HZ`: the OS's figure, else Linux's usual 100).
fn ticks_per_second() -> f64 {
    #[cfg(unix)]
    {
        // SAFETY: sysconf reads a configuration value and has no preconditions
        let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
        if t > 0 {
            return t as f64;
        }
    }
    100.0
}

/// The counters of `/proc/stat`'s text: its `cpu` line's user, nice, system, idle, iowait,
/// irq, softirq and steal (`None` when the line or a field is missing).
fn parse(text: &str) -> Option<(u64, u64, u64)> {
    let line = text.lines().find(|l| l.split_whitespace().next() == Some("cpu"))?;
    let v: Vec<u64> = line.split_whitespace().skip(1).take(8).map(|f| f.parse().ok()).collect::<Option<_>>()?;
    let [user, nice, system, idle, iowait, irq, softirq, steal] = <[u64; 8]>::try_from(v).ok()?;
    let busy = user + nice + system + irq + softirq;
    Some((busy, steal, busy + idle + iowait + steal))
}

impl Reading {
    /// Now, where the OS says (Linux); `None` elsewhere.
    pub fn now() -> Option<Reading> {
        let (busy, steal, total) = parse(&std::fs::read_to_string("/proc/stat").ok()?)?;
        let own = crate::profile::process_cpu_seconds()? * ticks_per_second();
        Some(Reading { busy, steal, total, own })
    }

    /// The shares from `self` to the later reading `end`; `None` when no tick passed.
    pub fn share_until(&self, end: &Reading) -> Option<MachineShare> {
        let total = end.total.checked_sub(self.total).filter(|&t| t > 0)? as f64;
        let steal = end.steal.saturating_sub(self.steal) as f64;
        let own = (end.own - self.own).max(0.0);
        let others = (end.busy.saturating_sub(self.busy) as f64 - own).max(0.0);
        Some(MachineShare { steal: (steal / total).min(1.0), others: (others / total).min(1.0) })
    }
}

impl MachineShare {
    /// The `loopgan bench` line.
    pub fn describe(&self) -> String {
        format!(
            "machine during the run: the hypervisor took {:.1}% of the CPUs' time (steal), other processes \
             used {:.1}%",
            100.0 * self.steal,
            100.0 * self.others
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const STAT: &str = "cpu  100 5 20 800 10 0 5 60 0 0\ncpu0 50 2 10 400 5 0 2 30 0 0\nintr 1 2 3\n";

    #[test]
    fn parses_the_all_cpu_line() {
        // busy = user + nice + system + irq + softirq; total adds idle, iowait and steal
        assert_eq!(parse(STAT), Some((130, 60, 1000)));
        assert_eq!(parse("cpu0 1 2 3 4 5 6 7 8\n"), None, "only per-CPU lines");
        assert_eq!(parse("cpu 1 2 3\n"), None, "too few fields");
    }

    #[test]
    fn shares_are_deltas_less_this_process() {
        let a = Reading { busy: 1000, steal: 50, total: 5000, own: 100.0 };
        // 400 ticks: 100 stolen, 250 busy of which this process used 150
        let b = Reading { busy: 1250, steal: 150, total: 5400, own: 250.0 };
        let s = a.share_until(&b).unwrap();
        assert!((s.steal - 0.25).abs() < 1e-12, "{s:?}");
        assert!((s.others - 0.25).abs() < 1e-12, "{s:?}");
        // this process's clock can run ahead of the ticks: never a negative share
        let c = Reading { own: 900.0, ..b };
        assert_eq!(a.share_until(&c).unwrap().others, 0.0);
        assert_eq!(a.share_until(&a), None, "no tick passed");
    }
}
