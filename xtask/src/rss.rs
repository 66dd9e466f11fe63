//! The process's peak resident memory (Linux `/proc/self/status` `VmHWM`), reset at the
//! start of each experiment (`/proc/self/clear_refs` `5`, Linux 4.0 and later) so that
//! each experiment's summary carries its own peak. Elsewhere both are no-ops: the
//! summary then says `n/a`.

/// Starts a new peak: the high-water mark becomes the current resident size.
pub fn reset_peak() {
    // A failure (another OS, a restricted /proc) leaves the process-wide peak, which
    // `peak_mib` still reports: at worst a later experiment shows an earlier one's peak.
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// The peak resident memory since the last [`reset_peak`] (or the process start), MiB.
pub fn peak_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    parse_vm_hwm(&status)
}

/// `VmHWM:    123456 kB` in a `/proc/PID/status` text, as MiB.
fn parse_vm_hwm(status: &str) -> Option<f64> {
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let mut words = line.split_whitespace().skip(1);
    let kib: f64 = words.next()?.parse().ok()?;
    (words.next() == Some("kB")).then_some(kib / 1024.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_high_water_mark_is_read_in_mib() {
        let status = "Name:\txtask\nVmPeak:\t  900000 kB\nVmHWM:\t  524288 kB\nVmRSS:\t 1000 kB\n";
        assert_eq!(parse_vm_hwm(status), Some(512.0));
        assert_eq!(parse_vm_hwm("VmHWM:\t12 MB\n"), None);
        assert_eq!(parse_vm_hwm("Name:\tx\n"), None);
    }

    #[test]
    fn a_peak_grows_with_a_big_allocation_and_a_reset_lowers_it() {
        if !std::path::Path::new("/proc/self/status").exists() {
            return; // not Linux: nothing to measure
        }
        reset_peak();
        let before = peak_mib().expect("Linux reports VmHWM");
        let block = vec![1u8; 256 << 20];
        std::hint::black_box(&block);
        let during = peak_mib().unwrap();
        assert!(during > before + 200.0, "{before} -> {during} MiB");
        drop(block);
        reset_peak();
        let after = peak_mib().unwrap();
        assert!(
            after < during - 200.0,
            "the reset kept {after} of {during} MiB"
        );
    }
}
