//! How much memory this machine (or the cgroup the process runs in) has: the bound that
//! [`Dims::check_buffers`](crate::Dims::check_buffers) holds user-given shapes to, and the
//! headroom the experiment runner sizes its parallelism by.
//!
//! Linux only (`/proc/meminfo`, cgroup v2 `memory.max`/`memory.current` or v1
//! `memory.limit_in_bytes`/`memory.usage_in_bytes`); elsewhere the functions return `None`
//! and nothing is bounded by them. Inside a container `/proc/meminfo` shows the host's memory,
//! hence the cgroup.

/// Memory the machine can hold at all, MiB: `MemTotal + SwapTotal`, or the cgroup's limit or
/// the process's address-space limit (`ulimit -v`) if lower. `None` where none can be read.
pub fn total_mib() -> Option<u64> {
    let host = std::fs::read_to_string("/proc/meminfo").ok().and_then(|t| {
        Some(meminfo_mib(&t, "MemTotal:")? + meminfo_mib(&t, "SwapTotal:").unwrap_or(0))
    });
    let cgroup = cgroup_limit_mib(
        read("/sys/fs/cgroup/memory.max")
            .or_else(|| read("/sys/fs/cgroup/memory/memory.limit_in_bytes")),
    );
    let address_space = read("/proc/self/limits").and_then(|t| address_space_limit_mib(&t));
    min_known(min_known(host, cgroup), address_space)
}

/// The soft "Max address space" limit of a `/proc/<pid>/limits` text, MiB (`None` if
/// unlimited or absent).
pub fn address_space_limit_mib(limits: &str) -> Option<u64> {
    let line = limits
        .lines()
        .find(|l| l.starts_with("Max address space"))?;
    let soft = line
        .trim_start_matches("Max address space")
        .split_whitespace()
        .next()?;
    let bytes: u64 = soft.parse().ok()?;
    Some(bytes / (1024 * 1024))
}

/// Memory available to new work, MiB: `MemAvailable`, or less if the cgroup leaves less
/// (limit − usage). `None` where neither can be read.
pub fn available_mib() -> Option<u64> {
    let host = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|t| meminfo_mib(&t, "MemAvailable:"));
    let cgroup = cgroup_headroom_mib(
        read("/sys/fs/cgroup/memory.max")
            .or_else(|| read("/sys/fs/cgroup/memory/memory.limit_in_bytes")),
        read("/sys/fs/cgroup/memory.current")
            .or_else(|| read("/sys/fs/cgroup/memory/memory.usage_in_bytes")),
    );
    min_known(host, cgroup)
}

fn read(path: &str) -> Option<String> {
    std::fs::read_to_string(path).ok()
}

fn min_known(a: Option<u64>, b: Option<u64>) -> Option<u64> {
    match (a, b) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// A cgroup's limit, MiB, from its limit file (bytes; `max`, or a value too large to be a
/// real limit, means none).
pub fn cgroup_limit_mib(limit: Option<String>) -> Option<u64> {
    let limit: u64 = limit?.trim().parse().ok()?;
    // cgroup v1 reports "no limit" as a huge number (about 2^63 rounded to pages).
    (limit < 1 << 60).then_some(limit / (1024 * 1024))
}

/// A cgroup's memory headroom, MiB, from its limit and usage files (bytes).
pub fn cgroup_headroom_mib(limit: Option<String>, usage: Option<String>) -> Option<u64> {
    let limit = cgroup_limit_mib(limit)?;
    let usage: u64 = usage.and_then(|u| u.trim().parse().ok()).unwrap_or(0);
    Some(limit.saturating_sub(usage / (1024 * 1024)))
}

/// The value of the `/proc/meminfo` line starting with `key` (kB in the file), in MiB.
pub fn meminfo_mib(meminfo: &str, key: &str) -> Option<u64> {
    let line = meminfo.lines().find(|l| l.starts_with(key))?;
    let mut parts = line.split_whitespace().skip(1);
    let kb: u64 = parts.next()?.parse().ok()?;
    (parts.next() == Some("kB")).then_some(kb / 1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_address_space_limit_is_read_in_mib() {
        let limits = "Limit                     Soft Limit           Hard Limit           Units\n\
                      Max cpu time              unlimited            unlimited            seconds\n\
                      Max address space         4096000000           unlimited            bytes\n";
        assert_eq!(address_space_limit_mib(limits), Some(3906));
        let unlimited = limits.replace("4096000000", "unlimited");
        assert_eq!(address_space_limit_mib(&unlimited), None);
        assert_eq!(address_space_limit_mib(""), None);
    }

    #[test]
    fn meminfo_values_are_read_in_mib() {
        let text = "MemTotal:       24576000 kB\nMemFree:  100 kB\nMemAvailable:   20971520 kB\n\
                    SwapTotal:  2097152 kB\n";
        assert_eq!(meminfo_mib(text, "MemAvailable:"), Some(20480));
        assert_eq!(meminfo_mib(text, "MemTotal:"), Some(24000));
        assert_eq!(meminfo_mib(text, "SwapTotal:"), Some(2048));
        assert_eq!(meminfo_mib("MemTotal: 1 kB\n", "MemAvailable:"), None);
        assert_eq!(meminfo_mib("MemAvailable: lots\n", "MemAvailable:"), None);
        assert_eq!(
            meminfo_mib("MemAvailable: 2048 MB\n", "MemAvailable:"),
            None,
            "unknown unit"
        );
    }

    #[test]
    fn cgroup_limits_and_headroom() {
        let s = |t: &str| Some(t.to_string());
        // 8 GiB limit, 3 GiB used: 5 GiB of headroom.
        assert_eq!(
            cgroup_headroom_mib(s("8589934592\n"), s("3221225472\n")),
            Some(5120)
        );
        assert_eq!(cgroup_limit_mib(s("8589934592\n")), Some(8192));
        assert_eq!(
            cgroup_headroom_mib(s("max\n"), s("1024\n")),
            None,
            "v2: no limit"
        );
        assert_eq!(cgroup_limit_mib(s("max\n")), None);
        assert_eq!(
            cgroup_headroom_mib(s("9223372036854771712\n"), s("1024\n")),
            None,
            "v1: no limit"
        );
        assert_eq!(
            cgroup_headroom_mib(s("1048576"), s("4194304")),
            Some(0),
            "over the limit"
        );
        assert_eq!(cgroup_headroom_mib(None, s("1")), None);
        assert_eq!(min_known(Some(3), Some(2)), Some(2));
        assert_eq!(min_known(None, Some(2)), Some(2));
        assert_eq!(min_known(None, None), None);
    }

    #[test]
    fn this_machine_reports_consistent_figures() {
        // On Linux both are known; the available memory never exceeds the total.
        if let (Some(t), Some(a)) = (total_mib(), available_mib()) {
            assert!(a <= t, "available {a} MiB > total {t} MiB");
            assert!(t > 0);
        }
    }
}
