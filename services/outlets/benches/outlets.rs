//! The outlets process with every outlet on and read (OpenTrack, OSC, Zenoh with a subscriber of
//! poses and samples, a poses file; LSL with an inlet on each stream when $MAGTRACK_LIBLSL names
//! a liblsl) at 200 poses and samples/s for 15 s: its CPU (% of one core, from /proc) and the
//! latency from a pose's publication to its OpenTrack datagram's arrival (loopback; median, p99,
//! max), and each thread's share of that CPU.
//! `cargo bench -p magtrack-outlets --bench outlets`; BENCH_ZENOH=off|poses|all (default all) and
//! BENCH_WITHOUT=opentrack,osc,file,lsl tell each outlet's share (BENCH_ZENOH=unsubscribed: with no
//! subscriber); BENCH_OUTLETS_BIN runs another build. Then the machine's floor: a bare thread
//! woken at the same rate that only sends what the outlets send (two loopback datagrams and one
//! loopback TCP write a pose; then two TCP writes more, LSL's), its CPU from its own clock; the
//! same sends split over three threads as the outlets' are (woken by a datagram, LSL's and Zenoh's
//! writes handed on); and the user-space encoding a pose.

use std::collections::{BTreeMap, HashMap};
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use magtrack_wire::clock::monotonic_ns;
use magtrack_wire::payload::{POSE_GAZE, POSE_LOCKED, SAMPLE_CALIBRATED};
use magtrack_wire::{MAX_SENSORS, Names, Pose, Sample, ipc};
use zenoh::Wait;

const RATE_HZ: f64 = 200.0;
const SECONDS: f64 = 15.0;

/// utime + stime of `pid`, s.
fn cpu_s(pid: u32) -> f64 {
    stat_cpu_s(&std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap())
}

/// utime + stime, s, of a `/proc/…/stat` line.
fn stat_cpu_s(stat: &str) -> f64 {
    // Fields after the command's closing parenthesis: state is the 3rd field, utime the 14th.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap();
    ticks / 100.0
}

/// Each thread's name and utime + stime, s, by thread id.
type ThreadCpu = HashMap<u32, (String, f64)>;

/// The threads of `pid` and their CPU so far.
fn thread_cpu_s(pid: u32) -> ThreadCpu {
    let mut threads = HashMap::new();
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else { return threads };
    for task in tasks.flatten() {
        let Ok(tid) = task.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(task.path().join("stat")) else { continue };
        let (Some(open), Some(close)) = (stat.find('('), stat.rfind(')')) else { continue };
        threads.insert(tid, (stat[open + 1..close].to_owned(), stat_cpu_s(&stat)));
    }
    threads
}

/// The CPU each thread name took between two `thread_cpu_s` readings, % of one core over
/// `elapsed_s`, the largest first (a thread started in between counts from zero; one that ended
/// in between is missing, its CPU only in the process's total).
fn per_thread_percent(before: &ThreadCpu, after: &ThreadCpu, elapsed_s: f64) -> Vec<(String, f64)> {
    let mut by_name: BTreeMap<String, f64> = BTreeMap::new();
    for (tid, (name, cpu)) in after {
        let start = before.get(tid).map_or(0.0, |(_, c)| *c);
        *by_name.entry(name.clone()).or_default() += 100.0 * (cpu - start) / elapsed_s;
    }
    let mut shares: Vec<(String, f64)> = by_name.into_iter().filter(|(_, p)| *p > 0.0).collect();
    shares.sort_by(|a, b| b.1.total_cmp(&a.1));
    shares
}

const FLOOR_SECONDS: f64 = 10.0;

/// Sleeps until the `i`th pose of a run started at `t0` is due (at RATE_HZ).
fn sleep_until_pose(t0: Instant, i: usize) {
    let due = t0 + Duration::from_secs_f64(i as f64 / RATE_HZ);
    if let Some(wait) = due.checked_duration_since(Instant::now()) {
        std::thread::sleep(wait);
    }
}

/// The CPU time of the calling thread so far, s.
fn this_thread_cpu_s() -> f64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// The OpenTrack-sized and OSC-sized datagrams' senders, each connected to a reader of its own
/// in another thread (reading until the floor's run ends).
fn floor_datagrams() -> impl FnMut() {
    let receivers: Vec<UdpSocket> = (0..2).map(|_| UdpSocket::bind("127.0.0.1:0").unwrap()).collect();
    let senders: Vec<UdpSocket> = receivers
        .iter()
        .map(|r| {
            let s = UdpSocket::bind("127.0.0.1:0").unwrap();
            s.connect(r.local_addr().unwrap()).unwrap();
            s
        })
        .collect();
    for r in receivers {
        r.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
        std::thread::spawn(move || {
            let mut buf = [0u8; 256];
            let until = Instant::now() + Duration::from_secs_f64(FLOOR_SECONDS + 2.0);
            while Instant::now() < until {
                let _ = r.recv(&mut buf);
            }
        });
    }
    let (opentrack, osc) = ([0u8; 48], [0u8; 44]);
    move || {
        let _ = senders[0].send(&opentrack);
        let _ = senders[1].send(&osc);
    }
}

/// One loopback TCP write of each of `tcp_bytes`, each connection to a reader of its own.
fn floor_writes(tcp_bytes: &[usize]) -> impl FnMut() + Send + use<> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let mut writes: Vec<(std::net::TcpStream, Vec<u8>)> = tcp_bytes
        .iter()
        .map(|&bytes| {
            let tcp = std::net::TcpStream::connect(listener.local_addr().unwrap()).unwrap();
            tcp.set_nodelay(true).unwrap();
            let (mut peer, _) = listener.accept().unwrap();
            std::thread::spawn(move || {
                let mut buf = [0u8; 4096];
                while std::io::Read::read(&mut peer, &mut buf).is_ok_and(|n| n > 0) {}
            });
            (tcp, vec![b' '; bytes])
        })
        .collect();
    move || {
        for (tcp, bytes) in &mut writes {
            std::io::Write::write_all(tcp, bytes).unwrap();
        }
    }
}

/// The CPU of a thread that, at RATE_HZ for FLOOR_SECONDS, sleeps until a pose is due and then
/// sends an OpenTrack-sized and an OSC-sized datagram and one TCP write of each of `tcp_bytes`:
/// what the wakes and loopback sends alone cost on this machine, % of one core.
fn floor_percent(tcp_bytes: &[usize]) -> f64 {
    let mut datagrams = floor_datagrams();
    let mut writes = floor_writes(tcp_bytes);
    std::thread::spawn(move || {
        let (c0, t0) = (this_thread_cpu_s(), Instant::now());
        for i in 0..(RATE_HZ * FLOOR_SECONDS) as usize {
            sleep_until_pose(t0, i);
            datagrams();
            writes();
        }
        100.0 * (this_thread_cpu_s() - c0) / t0.elapsed().as_secs_f64()
    })
    .join()
    .unwrap()
}

/// The same sends in the outlets' threads: a thread woken by a Unix datagram from a thread not
/// counted (as iceoryx2 wakes the service) sends the two datagrams and hands a pose, through a
/// channel each, to a thread writing `lsl_bytes` (the LSL pusher's place) and one writing
/// `zenoh_bytes` (Zenoh's transmit task's): the three threads' CPU, % of one core (the woken one,
/// the LSL writer, the Zenoh writer).
fn handed_floor_percent(lsl_bytes: &[usize], zenoh_bytes: &[usize]) -> [f64; 3] {
    let mut datagrams = floor_datagrams();
    let writer = |mut writes: Box<dyn FnMut() + Send>| {
        let (tx, rx) = std::sync::mpsc::sync_channel::<()>(64);
        let cpu = std::thread::spawn(move || {
            let c0 = this_thread_cpu_s();
            while rx.recv().is_ok() {
                writes();
            }
            this_thread_cpu_s() - c0
        });
        (tx, cpu)
    };
    let (lsl, lsl_cpu) = writer(Box::new(floor_writes(lsl_bytes)));
    let (zenoh, zenoh_cpu) = writer(Box::new(floor_writes(zenoh_bytes)));
    let (wake, woken) = std::os::unix::net::UnixDatagram::pair().unwrap();
    let t0 = Instant::now();
    let waker = std::thread::spawn(move || {
        for i in 0..(RATE_HZ * FLOOR_SECONDS) as usize {
            sleep_until_pose(t0, i);
            wake.send(b"p").unwrap();
        }
        wake.send(b"q").unwrap();
    });
    let woken_cpu = std::thread::spawn(move || {
        let (c0, mut buf) = (this_thread_cpu_s(), [0u8; 8]);
        while woken.recv(&mut buf).is_ok_and(|n| n == 1 && buf[0] == b'p') {
            datagrams();
            lsl.send(()).unwrap();
            zenoh.send(()).unwrap();
        }
        this_thread_cpu_s() - c0
    })
    .join()
    .unwrap();
    waker.join().unwrap();
    let elapsed_s = t0.elapsed().as_secs_f64();
    [woken_cpu, lsl_cpu.join().unwrap(), zenoh_cpu.join().unwrap()].map(|used_s| 100.0 * used_s / elapsed_s)
}

/// An LSL inlet, through liblsl's C API at `library`, on the stream of content type `kind`, read
/// until `stop`: the samples it got (0 if no such stream appeared within 10 s).
#[allow(unsafe_code)]
fn lsl_inlet(library: &str, kind: &str, stop: &std::sync::atomic::AtomicBool) -> u64 {
    use std::ffi::{CString, c_char, c_double, c_void};
    type Handle = *mut c_void;
    // SAFETY: liblsl's functions called as lsl_c.h declares them; the library outlives the calls.
    unsafe {
        let lib = libloading::Library::new(library).unwrap();
        let resolve: libloading::Symbol<
            unsafe extern "C" fn(*mut Handle, u32, *const c_char, *const c_char, i32, c_double) -> i32,
        > = lib.get(b"lsl_resolve_byprop\0").unwrap();
        let create: libloading::Symbol<unsafe extern "C" fn(Handle, i32, i32, i32) -> Handle> =
            lib.get(b"lsl_create_inlet\0").unwrap();
        let open: libloading::Symbol<unsafe extern "C" fn(Handle, c_double, *mut i32)> =
            lib.get(b"lsl_open_stream\0").unwrap();
        let pull: libloading::Symbol<unsafe extern "C" fn(Handle, *mut c_double, i32, c_double, *mut i32) -> c_double> =
            lib.get(b"lsl_pull_sample_d\0").unwrap();
        let destroy: libloading::Symbol<unsafe extern "C" fn(Handle)> = lib.get(b"lsl_destroy_inlet\0").unwrap();
        let (prop, value) = (CString::new("type").unwrap(), CString::new(kind).unwrap());
        let mut info: Handle = std::ptr::null_mut();
        if resolve(&mut info, 1, prop.as_ptr(), value.as_ptr(), 1, 10.0) < 1 {
            return 0;
        }
        let inlet = create(info, 360, 0, 1);
        let mut ec = 0;
        open(inlet, 5.0, &mut ec);
        // Both streams have 7 channels (liblsl wants the buffer to be exactly that).
        let (mut buf, mut got) = ([0.0f64; 7], 0);
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            if pull(inlet, buf.as_mut_ptr(), buf.len() as i32, 0.2, &mut ec) != 0.0 {
                got += 1;
            }
        }
        destroy(inlet);
        got
    }
}

/// The `i`th pose of the run, published at `now`: locked, with a gaze.
fn pose(i: usize, now: u64) -> Pose {
    let t = i as f64 / RATE_HZ;
    Pose {
        seq: i as u64,
        device_time_us: (t * 1e6) as u64,
        sample_host_monotonic_ns: now,
        sample_host_utc_ns: magtrack_wire::clock::utc_ns(),
        sample_published_monotonic_ns: now,
        sample_stream_index: i as u64,
        r_mm: [1.0, 2.0, -25.0],
        quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
        gaze: [(t * 2.0).sin() * 0.2, (t * 3.0).cos() * 0.2, -0.95],
        torsion_deg: t.sin(),
        rms_nt: 30.0,
        status: POSE_LOCKED,
        flags: POSE_GAZE,
        ..Pose::unfitted(9)
    }
}

/// The `i`th sample of the run (8 sensors), published at `now`.
fn sample(i: usize, now: u64) -> Sample {
    let t = i as f64 / RATE_HZ;
    let mut field_ut = [[0.0; 3]; MAX_SENSORS];
    field_ut[..8].iter_mut().enumerate().for_each(|(k, f)| *f = [20.0 + k as f64, -3.0, t.sin()]);
    Sample {
        seq: i as u64,
        device_time_us: (t * 1e6) as u64,
        host_monotonic_ns: now,
        host_utc_ns: magtrack_wire::clock::utc_ns(),
        published_monotonic_ns: now,
        stream_index: i as u64,
        field_ut,
        raw_counts: [[0; 3]; MAX_SENSORS],
        sensor_status: [0; MAX_SENSORS],
        config_epoch: 1,
        flags: SAMPLE_CALIBRATED,
        rate_hz: RATE_HZ as u16,
        range_ut: 800,
        averaging: 1,
        sensor_count: 8,
    }
}

/// What the outlets make of a pose in user space, without the sends: a poses-file row and the
/// Zenoh JSON of a pose and of its sample; µs per pose, medians of 7 rounds of 2,000, in a hot
/// loop (live, after 5 ms asleep, caches are cold and the same work takes longer).
fn encoding_us() -> (f64, f64, f64) {
    use magtrack_outlets::pose_file::PoseFile;
    use magtrack_wire::stream_json::{pose_json, sample_json};
    let per_pose_us = |work: &mut dyn FnMut(usize)| {
        let mut rounds: Vec<f64> = (0..7)
            .map(|r| {
                let t0 = Instant::now();
                (0..2000).for_each(|i| work(r * 2000 + i));
                t0.elapsed().as_secs_f64() * 1e6 / 2000.0
            })
            .collect();
        rounds.sort_by(f64::total_cmp);
        rounds[3]
    };
    let dir = tempfile::tempdir().unwrap();
    let t0 = Instant::now();
    let mut file = PoseFile::create(dir.path(), "encoding.csv", t0).unwrap();
    // The poses' own times: the rows reach the file every 100 ms of them, as live.
    let row = per_pose_us(&mut |i| {
        file.push(&pose(i, 0), "finite", t0 + Duration::from_millis(5 * i as u64)).unwrap();
    });
    let pose_doc = per_pose_us(&mut |i| drop(std::hint::black_box(pose_json(&pose(i, 0)))));
    let sample_doc = per_pose_us(&mut |i| drop(std::hint::black_box(sample_json(&sample(i, 0)))));
    (row, pose_doc, sample_doc)
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn main() {
    let namespace = format!("outlets-bench-{}", std::process::id());
    let names = Names::new(&namespace);
    let dir = tempfile::tempdir().unwrap();
    let (opentrack, osc) = (UdpSocket::bind("127.0.0.1:0").unwrap(), UdpSocket::bind("127.0.0.1:0").unwrap());
    opentrack.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    osc.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    // BENCH_WITHOUT=opentrack,osc,file,lsl: outlets left off, to tell each one's share.
    let without = std::env::var("BENCH_WITHOUT").unwrap_or_default();
    let on = |outlet: &str| !without.split(',').any(|w| w.trim() == outlet);
    let lsl = on("lsl") && std::env::var("MAGTRACK_LIBLSL").is_ok_and(|p| !p.is_empty());
    let (opentrack_on, osc_on, file_on) = (on("opentrack"), on("osc"), on("file"));
    let config = dir.path().join("outlets.toml");
    let zenoh_port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    // BENCH_ZENOH=off|poses|all|unsubscribed (default all): the Zenoh outlet's share of the
    // cost; `unsubscribed` publishes poses and samples with no subscriber.
    let zenoh_mode = std::env::var("BENCH_ZENOH").unwrap_or_else(|_| "all".into());
    let (zenoh_on, zenoh_samples) = (zenoh_mode != "off", zenoh_mode == "all" || zenoh_mode == "unsubscribed");
    std::fs::write(
        &config,
        format!(
            "[outlets.lsl]\nenabled = {lsl}\n[outlets.opentrack]\nenabled = {opentrack_on}\naddress = \"{}\"\n\
             [outlets.osc]\nenabled = {osc_on}\naddress = \"{}\"\n[outlets.file]\nfolder = \"{}\"\n\
             [outlets.zenoh]\nenabled = {zenoh_on}\nsamples = {zenoh_samples}\nlisten = [\"tcp/127.0.0.1:{zenoh_port}\"]\nmulticast_scouting = false\n",
            opentrack.local_addr().unwrap(),
            osc.local_addr().unwrap(),
            dir.path().join("poses").display()
        ),
    )
    .unwrap();
    let node = ipc::node("outlets-bench").unwrap();
    let publisher = ipc::StreamPublisher::new(
        &ipc::poses(&node, &names.poses()).unwrap(),
        &ipc::wake(&node, &names.poses_wake()).unwrap(),
    )
    .unwrap();
    let samples = ipc::StreamPublisher::new(
        &ipc::samples(&node, &names.samples()).unwrap(),
        &ipc::wake(&node, &names.samples_wake()).unwrap(),
    )
    .unwrap();
    let client: ipc::ControlClient =
        ipc::control(&node, &names.outlets_control()).unwrap().client_builder().create().unwrap();
    // BENCH_OUTLETS_BIN: another build of the service (an A/B comparison in one run).
    let binary = std::env::var("BENCH_OUTLETS_BIN").unwrap_or_else(|_| env!("CARGO_BIN_EXE_magtrack-outlets").into());
    let mut child = Command::new(binary)
        .args(["--config", config.to_str().unwrap()])
        .env("MAGTRACK_NAMESPACE", &namespace)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let get = magtrack_wire::outlets::OutletsRequest::Get;
    while ipc::call(&node, &client, &get, Duration::from_millis(200)).is_err() {
        assert!(Instant::now() < deadline, "the outlets service did not answer");
    }
    let start_file = magtrack_wire::outlets::OutletsRequest::FileStart { name: Some("bench.csv".into()) };
    if file_on {
        ipc::call(&node, &client, &start_file, Duration::from_secs(2)).unwrap();
    }
    let (mut inlets, inlets_stop) = (Vec::new(), Arc::new(std::sync::atomic::AtomicBool::new(false)));
    if lsl {
        // The LSL streams open once the rate is known: the acquisition's status says it.
        let status = ipc::status(&node, &names.acquisition_status()).unwrap().publisher_builder().create().unwrap();
        let doc = serde_json::json!({"time_monotonic_ns": monotonic_ns(), "config": {"rate_hz": RATE_HZ as u32}});
        let _ = status.send_copy(magtrack_wire::JsonMessage::encode(&doc).unwrap());
        std::mem::forget(status);
        // An inlet on each stream, as a recorder would: each connected inlet is sent every sample.
        let library = std::env::var("MAGTRACK_LIBLSL").unwrap();
        inlets = ["MoCap", "Gaze"]
            .into_iter()
            .map(|kind| {
                let (library, stop) = (library.clone(), inlets_stop.clone());
                std::thread::spawn(move || lsl_inlet(&library, kind, &stop))
            })
            .collect();
    }

    // A Zenoh subscriber (another session, in this process) of the poses and samples.
    let mut zc = zenoh::Config::default();
    zc.insert_json5("mode", "\"peer\"").unwrap();
    zc.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{zenoh_port}\"]")).unwrap();
    zc.insert_json5("listen/endpoints", "[]").unwrap();
    zc.insert_json5("scouting/multicast/enabled", "false").unwrap();
    let zenoh_got = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let subscriber = (zenoh_on && zenoh_mode != "unsubscribed").then(|| {
        let deadline = Instant::now() + Duration::from_secs(20);
        let session = loop {
            match zenoh::open(zc.clone()).wait() {
                Ok(s) => break s,
                Err(e) => assert!(Instant::now() < deadline, "no Zenoh session: {e}"),
            }
            std::thread::sleep(Duration::from_millis(200));
        };
        let subscribers: Vec<_> = ["poses", "samples"]
            .into_iter()
            .map(|tail| {
                let got = zenoh_got.clone();
                session
                    .declare_subscriber(names.zenoh_key(tail))
                    .callback(move |_| {
                        got.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    })
                    .wait()
                    .unwrap()
            })
            .collect();
        (session, subscribers)
    });
    // Time for the LSL inlets to connect (their streams open at the rate's status, read every
    // 50 ms, and resolving takes a multicast round).
    std::thread::sleep(Duration::from_secs(if lsl { 3 } else { 1 }));

    // Arrival times of the OpenTrack datagrams, in order; the OSC socket is drained.
    let arrivals = Arc::new(Mutex::new(Vec::new()));
    let sink = arrivals.clone();
    let total = (RATE_HZ * SECONDS) as usize;
    std::thread::spawn(move || {
        let mut buf = [0u8; 64];
        let until = Instant::now() + Duration::from_secs_f64(SECONDS + 10.0);
        while Instant::now() < until {
            if opentrack.recv(&mut buf).is_ok() {
                sink.lock().unwrap().push(monotonic_ns());
            }
        }
    });
    std::thread::spawn(move || {
        let mut buf = [0u8; 256];
        let until = Instant::now() + Duration::from_secs_f64(SECONDS + 10.0);
        while Instant::now() < until {
            let _ = osc.recv(&mut buf);
        }
    });
    let (cpu0, threads0) = (cpu_s(child.id()), thread_cpu_s(child.id()));
    let t0 = Instant::now();
    let mut published = Vec::with_capacity(total);
    for i in 0..total {
        sleep_until_pose(t0, i);
        let now = monotonic_ns();
        let (pose, sample) = (pose(i, now), sample(i, now));
        samples.send(sample).unwrap();
        published.push(monotonic_ns());
        publisher.send(pose).unwrap();
    }
    let elapsed = t0.elapsed().as_secs_f64();
    let cpu = cpu_s(child.id()) - cpu0;
    let threads = per_thread_percent(&threads0, &thread_cpu_s(child.id()), elapsed);
    std::thread::sleep(Duration::from_millis(500));
    inlets_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let arrivals = arrivals.lock().unwrap().clone();
    let _ = child.kill();
    let _ = child.wait();
    drop(subscriber);
    let zenoh_messages = zenoh_got.load(std::sync::atomic::Ordering::Relaxed);
    let lsl_got: Vec<u64> = inlets.into_iter().map(|h| h.join().unwrap()).collect();
    let mut latency_ms: Vec<f64> =
        published.iter().zip(&arrivals).map(|(p, a)| a.saturating_sub(*p) as f64 / 1e6).collect();
    latency_ms.sort_by(f64::total_cmp);
    println!(
        "outlets bench ({} outlets on: opentrack, osc, file{}, zenoh {zenoh_mode}): {total} poses and samples in {elapsed:.1} s; \
         CPU {:.2} % of one core; {} datagrams, {zenoh_messages} Zenoh messages of {}, LSL inlets' samples {lsl_got:?}; \
         publication → datagram arrival median {:.3} ms, p99 {:.3} ms, max {:.3} ms",
        if lsl { 4 } else { 3 } + usize::from(zenoh_on),
        if lsl { ", lsl" } else { "" },
        100.0 * cpu / elapsed,
        arrivals.len(),
        2 * total,
        percentile(&latency_ms, 0.5),
        percentile(&latency_ms, 0.99),
        latency_ms.last().copied().unwrap_or(f64::NAN),
    );
    let shares: Vec<String> = threads.iter().map(|(name, p)| format!("{name} {p:.2} %")).collect();
    println!("its threads (by name, % of one core): {}", shares.join(", "));
    // Zenoh's pose and sample mostly share a write of about 1.5 KB; an LSL sample is 65 bytes.
    let handed = handed_floor_percent(&[65, 65], &[1500]);
    println!(
        "the machine's floor (a bare thread woken at {RATE_HZ} Hz sending, a pose, two loopback datagrams and \
         one loopback TCP write to a reader): CPU {:.2} % of one core; and with the LSL streams' two more \
         TCP writes, to a reader each, as every outlet read needs: {:.2} %; the same sends from the outlets' \
         three threads (woken by a datagram, handing the LSL and the Zenoh writes each to a thread of its own): \
         {:.2} % ({:.2} % the woken one, {:.2} % LSL's, {:.2} % Zenoh's)",
        floor_percent(&[1500]),
        floor_percent(&[1500, 65, 65]),
        handed.iter().sum::<f64>(),
        handed[0],
        handed[1],
        handed[2],
    );
    let (row, pose_doc, sample_doc) = encoding_us();
    println!(
        "encoding, µs per pose in a hot loop: poses-file row {row:.2}, Zenoh pose JSON {pose_doc:.2}, Zenoh sample JSON {sample_doc:.2}"
    );
}
