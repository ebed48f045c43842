//! Thread priorities. The fusion worker, the terrain thread and the optical-flow worker do heavy background work (an
//! MRF solve is a few hundred milliseconds of one core); on a small flight computer they must
//! not delay ingest and the state estimator, which answer in microseconds. Each lowers its own
//! priority (a higher nice value, which needs no privilege) when it starts, and the two
//! latency-critical threads raise theirs ([`set_own_critical`]).

/// Nice value of the fusion worker ("dem-fusion") where the critical threads cannot run
/// real-time.
pub const FUSION_NICE: i32 = 10;
/// Nice value of the terrain thread ("terrain": LIDAR and camera onto the maps) where the
/// critical threads cannot run real-time.
pub const TERRAIN_NICE: i32 = 5;
/// Nice value of the optical-flow worker ("optical-flow": 5-25 ms a camera frame; its velocity
/// reaches the filter a few milliseconds later either way).
pub const FLOW_NICE: i32 = 5;

/// The background stages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Background {
    Fusion,
    Terrain,
    Flow,
}

impl Background {
    /// The stage's nice value. Where the critical threads run real-time (`realtime`), nothing
    /// of normal priority can delay them, so the two stages on the frame -> site path (the
    /// terrain thread's preparation and the fusion with its assessment) keep the default
    /// priority: at nice 10 the fusion's weight is a tenth of a default thread's, so under load
    /// (the API's workers answering 1000 queries/s) it gave them the core while frame -> site
    /// waited. Otherwise they give way to the estimator, which then runs at nice
    /// [`CRITICAL_NICE`] or the default.
    pub fn nice(self, realtime: bool) -> i32 {
        match (self, realtime) {
            (Background::Fusion | Background::Terrain, true) => 0,
            (Background::Fusion, false) => FUSION_NICE,
            (Background::Terrain, false) => TERRAIN_NICE,
            (Background::Flow, _) => FLOW_NICE,
        }
    }
}

/// Sets the calling thread's priority for `stage` (see [`Background::nice`]).
pub fn set_own_background(stage: Background) {
    set_own_nice(stage.nice(realtime_allowed()));
}

/// Whether this process may run threads SCHED_FIFO (probed once, on a short-lived thread).
pub fn realtime_allowed() -> bool {
    static ALLOWED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ALLOWED.get_or_init(|| {
        std::thread::spawn(|| set_own_fifo().is_ok())
            .join()
            .unwrap_or(false)
    })
}

/// Makes the calling thread SCHED_FIFO at the lowest real-time priority.
fn set_own_fifo() -> Result<(), thread_priority::Error> {
    use thread_priority::unix::{
        RealtimeThreadSchedulePolicy, ThreadSchedulePolicy, set_thread_priority_and_policy,
        thread_native_id,
    };
    set_thread_priority_and_policy(
        thread_native_id(),
        thread_priority::ThreadPriority::Min,
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
}

/// Nice value of the latency-critical threads (the pipeline thread, i.e. the state estimator,
/// and the iceoryx2 ingest thread) where real-time scheduling is refused; see
/// [`set_own_critical`].
pub const CRITICAL_NICE: i32 = -10;

/// How a latency-critical thread ended up scheduled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Critical {
    /// SCHED_FIFO at its lowest priority: it preempts every normal thread at once on wake-up.
    Fifo,
    /// A normal thread at [`CRITICAL_NICE`] (SCHED_FIFO was refused).
    Nice,
    /// A normal thread at the default priority (both were refused).
    Default,
}

/// Makes the calling thread latency-critical: SCHED_FIFO at the lowest real-time priority
/// where allowed (root or CAP_SYS_NICE, as on a flight computer), else nice [`CRITICAL_NICE`],
/// else the default (logged). Only for threads that block between short pieces of work: a
/// SCHED_FIFO thread that spun would starve the normal ones (the kernel's real-time throttling
/// still leaves them 5 %). Measured with `pinpointd --demo` on 2 shared cores, iceoryx2
/// publish -> accepted p99 went from <= 2 ms at nice -10 to <= 500 us with SCHED_FIFO: a nice
/// value only weighs the share of the CPU, it does not make a waking thread run first.
pub fn set_own_critical() -> Critical {
    match set_own_fifo() {
        Ok(()) => Critical::Fifo,
        Err(e) => {
            let name = std::thread::current().name().unwrap_or("?").to_owned();
            tracing::info!(
                thread = name,
                "SCHED_FIFO refused ({e:?}); trying nice {CRITICAL_NICE}"
            );
            if set_own_nice(CRITICAL_NICE) {
                Critical::Nice
            } else {
                Critical::Default
            }
        }
    }
}

/// Sets the calling thread's nice value to `nice` (Linux: per thread). A failure is logged and
/// otherwise ignored: the thread runs at the default priority. Returns whether it was set.
pub fn set_own_nice(nice: i32) -> bool {
    let tid = rustix::thread::gettid();
    let set = rustix::process::setpriority_process(Some(tid), nice);
    if let Err(e) = &set {
        let name = std::thread::current().name().unwrap_or("?").to_owned();
        if nice < 0 {
            tracing::info!(
                thread = name,
                "runs at the default priority: nice {nice} needs CAP_SYS_NICE ({e})"
            );
        } else {
            tracing::debug!(
                thread = name,
                "cannot set this thread's nice value to {nice}: {e}"
            );
        }
    }
    set.is_ok()
}

/// Pause hints a keep-awake spinner runs between yields (~1-2 µs). The kernel gives the CPU
/// of a thread that yields to the next runnable one, SCHED_IDLE or not, until its next tick:
/// the fusion pool's idle workers wait for work by yielding, and without the spinners'
/// own yields a worker lost up to a tick each time, which was the split passes' whole gain.
const SPINS_PER_YIELD: usize = 64;

/// Keeps every CPU this process may run on out of its idle state, so that a latency-critical
/// thread woken by a frame starts at once. On a virtual machine an idle vCPU halts and returns
/// to the host, which must schedule it again before the woken thread can run: measured on the
/// 2-vCPU dev VM (no cpuidle driver) with an eventfd woken every 2 ms from another process,
/// wake-up latency p50 26-37 us and p99 85-170 us with the vCPUs halting, against p50 2-4 us and
/// p99 11-20 us with them kept awake. This is `idle=poll` for one process: a SCHED_IDLE thread
/// per CPU spins (with the CPU's pause hint) only when nothing else wants that CPU, and any
/// normal or real-time thread that wakes there preempts it at once. The price is power: the
/// CPUs never sleep while pinpointd runs (`pipeline.keep_cores_awake = false` lets them).
#[derive(Debug)]
pub struct KeepAwake {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    spinners: Vec<std::thread::JoinHandle<()>>,
}

impl KeepAwake {
    /// Starts one spinner on each CPU of this process's affinity mask. A spinner that cannot
    /// be pinned or made SCHED_IDLE stops at once (logged): spinning at normal priority would
    /// take the CPU from real work.
    pub fn start() -> KeepAwake {
        use std::sync::atomic::{AtomicBool, Ordering};
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let cgroups = std::fs::read_to_string("/proc/self/cgroup").unwrap_or_default();
        let quota = cpu_quota(&cgroups, |p| std::fs::read_to_string(p).ok());
        let cpus: Vec<usize> = match (quota, rustix::thread::sched_getaffinity(None)) {
            // The spinners' time counts against a CPU quota like any other, so they would get
            // the whole group throttled.
            (Some(limit), _) => {
                tracing::info!(
                    "cores not kept awake: the process runs under a CPU quota ({limit})"
                );
                Vec::new()
            }
            (None, Ok(set)) => (0..rustix::thread::CpuSet::MAX_CPU)
                .filter(|&c| set.is_set(c))
                .collect(),
            (None, Err(e)) => {
                tracing::info!("cores not kept awake: cannot read the CPU affinity ({e})");
                Vec::new()
            }
        };
        let spinners = cpus
            .into_iter()
            .filter_map(|cpu| {
                let stop = stop.clone();
                std::thread::Builder::new()
                    .name(format!("keep-awake-{cpu}"))
                    .spawn(move || {
                        if let Err(why) = become_idle_spinner(cpu) {
                            tracing::info!(cpu, "core not kept awake: {why}");
                            return;
                        }
                        while !stop.load(Ordering::Relaxed) {
                            for _ in 0..SPINS_PER_YIELD {
                                std::hint::spin_loop();
                            }
                            // A runnable thread that gave way (a pool worker waiting for work
                            // yields) gets the CPU back now rather than at the next tick.
                            std::thread::yield_now();
                        }
                    })
                    .map_err(|e| tracing::info!(cpu, "core not kept awake: {e}"))
                    .ok()
            })
            .collect();
        KeepAwake { stop, spinners }
    }

    /// How many spinner threads were started (one per CPU in the affinity mask; none under a
    /// CPU quota).
    pub fn spinners(&self) -> usize {
        self.spinners.len()
    }
}

impl Drop for KeepAwake {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for s in self.spinners.drain(..) {
            let _ = s.join();
        }
    }
}

/// The CPU bandwidth limit over this process's cgroup or one of its ancestors, if any:
/// `cgroups` is `/proc/self/cgroup`, `read` reads a file. cgroup v2 (`cpu.max` other than
/// `max ...`) and v1 (`cpu.cfs_quota_us` other than -1), under the usual `/sys/fs/cgroup`
/// mounts. Names the file and its value.
fn cpu_quota(cgroups: &str, read: impl Fn(&std::path::Path) -> Option<String>) -> Option<String> {
    let root = std::path::Path::new("/sys/fs/cgroup");
    for line in cgroups.lines() {
        let mut parts = line.splitn(3, ':');
        let (Some(_), Some(controllers), Some(path)) = (parts.next(), parts.next(), parts.next())
        else {
            continue;
        };
        let (base, file) = if controllers.is_empty() {
            (root.to_path_buf(), "cpu.max")
        } else if controllers.split(',').any(|c| c == "cpu") {
            (root.join(controllers), "cpu.cfs_quota_us")
        } else {
            continue;
        };
        let mut dir = base.join(path.trim_start_matches('/'));
        loop {
            let at = dir.join(file);
            if let Some(value) = read(&at) {
                let value = value.trim();
                let limited = match file {
                    "cpu.max" => value.split_whitespace().next().is_some_and(|q| q != "max"),
                    _ => value.parse::<i64>().is_ok_and(|q| q >= 0),
                };
                if limited {
                    return Some(format!("{} = {value}", at.display()));
                }
            }
            if dir == base || !dir.pop() {
                break;
            }
        }
    }
    None
}

/// Pins the calling thread to `cpu` and makes it SCHED_IDLE.
fn become_idle_spinner(cpu: usize) -> Result<(), String> {
    use thread_priority::unix::{
        NormalThreadSchedulePolicy, ThreadSchedulePolicy, set_thread_priority_and_policy,
        thread_native_id,
    };
    let mut one = rustix::thread::CpuSet::new();
    one.set(cpu);
    rustix::thread::sched_setaffinity(None, &one).map_err(|e| format!("cannot pin: {e}"))?;
    set_thread_priority_and_policy(
        thread_native_id(),
        thread_priority::ThreadPriority::Min,
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Idle),
    )
    .map_err(|e| format!("SCHED_IDLE refused: {e:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thread_lowers_only_its_own_priority() {
        let before = rustix::process::getpriority_process(None).unwrap();
        let inside = std::thread::spawn(|| {
            set_own_nice(FUSION_NICE);
            rustix::process::getpriority_process(Some(rustix::thread::gettid())).unwrap()
        })
        .join()
        .unwrap();
        assert_eq!(inside, FUSION_NICE.max(before));
        let after = rustix::process::getpriority_process(Some(rustix::thread::gettid())).unwrap();
        assert_eq!(after, before);
    }

    #[test]
    fn a_critical_thread_says_how_it_is_scheduled() {
        use thread_priority::unix::{
            RealtimeThreadSchedulePolicy, ThreadSchedulePolicy, thread_schedule_policy,
        };
        let (how, policy, nice) = std::thread::spawn(|| {
            let how = set_own_critical();
            let policy = thread_schedule_policy().unwrap();
            let nice =
                rustix::process::getpriority_process(Some(rustix::thread::gettid())).unwrap();
            (how, policy, nice)
        })
        .join()
        .unwrap();
        let fifo = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
        match how {
            Critical::Fifo => assert_eq!(policy, fifo),
            Critical::Nice => {
                assert_ne!(policy, fifo);
                assert_eq!(nice, CRITICAL_NICE);
            }
            Critical::Default => assert_ne!(policy, fifo),
        }
        // The test thread itself is untouched.
        assert_ne!(thread_schedule_policy().unwrap(), fifo);
    }

    #[test]
    fn kept_awake_cores_spin_only_at_idle_priority_and_stop_on_drop() {
        let own = std::fs::read_to_string("/proc/self/cgroup").unwrap_or_default();
        let quota = cpu_quota(&own, |p| std::fs::read_to_string(p).ok());
        // Under a CPU quota none start (their time would count against it).
        let cpus = match quota {
            Some(_) => 0,
            None => rustix::thread::sched_getaffinity(None).unwrap().count() as usize,
        };
        let awake = KeepAwake::start();
        assert_eq!(awake.spinners(), cpus, "quota: {quota:?}");
        // Each spinner is SCHED_IDLE and pinned to one CPU: read back from /proc.
        std::thread::sleep(std::time::Duration::from_millis(50));
        let tids: Vec<i32> = std::fs::read_dir("/proc/self/task")
            .unwrap()
            .filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok())
            .collect();
        let mut spinning = 0;
        for tid in tids {
            let comm =
                std::fs::read_to_string(format!("/proc/self/task/{tid}/comm")).unwrap_or_default();
            if !comm.starts_with("keep-awake-") {
                continue;
            }
            spinning += 1;
            let pid = rustix::process::Pid::from_raw(tid).unwrap();
            let mask = rustix::thread::sched_getaffinity(Some(pid)).unwrap();
            assert_eq!(mask.count(), 1, "{comm}");
            // The policy is the stat file's 41st field; SCHED_IDLE is 5 (sched(7)).
            let stat = std::fs::read_to_string(format!("/proc/self/task/{tid}/stat")).unwrap();
            let after_comm = &stat[stat.rfind(')').unwrap() + 2..];
            let policy_field: i32 = after_comm.split(' ').nth(38).unwrap().parse().unwrap();
            assert_eq!(policy_field, 5, "{comm}");
        }
        assert_eq!(spinning, cpus);
        drop(awake);
        let left = std::fs::read_dir("/proc/self/task")
            .unwrap()
            .filter_map(|e| {
                let tid = e.ok()?.file_name();
                std::fs::read_to_string(format!("/proc/self/task/{}/comm", tid.to_str()?)).ok()
            })
            .filter(|c| c.starts_with("keep-awake-"))
            .count();
        assert_eq!(left, 0);
    }

    #[test]
    fn a_cpu_quota_over_the_process_is_found_in_either_cgroup_version() {
        use std::collections::HashMap;
        let files = |entries: &[(&str, &str)]| {
            let map: HashMap<String, String> = entries
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect();
            move |p: &std::path::Path| map.get(p.to_str()?).cloned()
        };
        // v2, limited on an ancestor.
        let v2 = "0::/a/b\n";
        let limited = files(&[
            ("/sys/fs/cgroup/a/b/cpu.max", "max 100000\n"),
            ("/sys/fs/cgroup/a/cpu.max", "150000 100000\n"),
        ]);
        let found = cpu_quota(v2, limited).unwrap();
        assert!(
            found.contains("/sys/fs/cgroup/a/cpu.max = 150000"),
            "{found}"
        );
        assert_eq!(
            cpu_quota(v2, files(&[("/sys/fs/cgroup/a/b/cpu.max", "max 100000")])),
            None
        );
        // v1, with the controllers mounted together.
        let v1 = "4:memory:/x\n2:cpu,cpuacct:/x/y\n";
        let found = cpu_quota(
            v1,
            files(&[("/sys/fs/cgroup/cpu,cpuacct/x/y/cpu.cfs_quota_us", "50000")]),
        )
        .unwrap();
        assert!(found.ends_with("= 50000"), "{found}");
        assert_eq!(
            cpu_quota(
                v1,
                files(&[("/sys/fs/cgroup/cpu,cpuacct/x/y/cpu.cfs_quota_us", "-1")])
            ),
            None
        );
    }
}
