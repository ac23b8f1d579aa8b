//! This process's resource use as Linux reports it (`/proc/self`): what benchmarks and the
//! replay's summary line quote. `None` where `/proc` is not there.

/// CPU time of this process so far (user + system, every thread), s (`/proc/self/stat`, in
/// the kernel's fixed 100 Hz user ticks).
pub fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name: state is field 3, utime 14 and stime 15.
    let rest = stat.rsplit_once(')')?.1;
    let mut fields = rest.split_whitespace().skip(11);
    let utime: f64 = fields.next()?.parse().ok()?;
    let stime: f64 = fields.next()?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

/// Peak resident set size of this process, MB (`VmHWM` of `/proc/self/status`).
pub fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kb / 1024.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_this_process() {
        // Spin a little so that at least one tick of CPU time accrues.
        let t = std::time::Instant::now();
        let mut x = 0u64;
        while t.elapsed().as_millis() < 30 {
            x = x.wrapping_add(std::hint::black_box(1));
        }
        assert!(x > 0);
        let cpu = cpu_seconds().expect("Linux /proc");
        assert!(cpu > 0.0 && cpu < 1e6, "{cpu}");
        let rss = peak_rss_mb().expect("Linux /proc");
        assert!(rss > 1.0 && rss < 1e6, "{rss}");
    }
}
