//! The dropout fault in the offline mode: the samples of the window are left out (a gap in seq)
//! and from its start the assembly is elsewhere, as in the live board (same motion code).

use magtrack_physics::{Config, Vec3};
use magtrack_simulator::{Sampler, Scenario, read_truth, truth_frames, write_samples_csv};

#[test]
fn offline_dropout_leaves_its_samples_out_and_the_assembly_elsewhere() {
    let dir = tempfile::tempdir().unwrap();
    let physics = Config::defaults();
    let mut scenario = Scenario::preset("helical").unwrap();
    let truth_of = |scenario: &Scenario, name: &str| {
        let mut sampler = Sampler::new(scenario, &physics, 5, true).unwrap();
        let (csv, truth) = (dir.path().join(format!("{name}.csv")), dir.path().join(format!("{name}.jsonl")));
        let mut writer = magtrack_simulator::TruthWriter::create(&truth).unwrap();
        write_samples_csv(&mut sampler, 100, 300, &csv, Some(&mut writer)).unwrap();
        drop(writer);
        let seqs: Vec<u64> = std::fs::read_to_string(&csv)
            .unwrap()
            .lines()
            .skip(1)
            .map(|row| row.split(',').next().unwrap().parse().unwrap())
            .collect();
        let (_, lines) = read_truth(&truth).unwrap();
        let r: Vec<(u64, Vec3)> = truth_frames(&lines).iter().map(|f| (f.seq, Vec3::from(f.pose.r_mm))).collect();
        (seqs, r)
    };
    let (plain_seqs, plain_r) = truth_of(&scenario, "plain");
    scenario.faults.dropouts.push(magtrack_simulator::Window { at_s: 1.0, duration_s: 0.5 });
    let (seqs, r) = truth_of(&scenario, "dropout");
    // 1.0 s ≤ t < 1.5 s at 100 Sa/s: samples 100–149 are not written, the rest are.
    let expected: Vec<u64> = (0..300).filter(|n| !(100..150).contains(n)).collect();
    assert_eq!(plain_seqs, (0..300).collect::<Vec<_>>());
    assert_eq!(seqs, expected);
    assert_eq!(r.iter().map(|(s, _)| *s).collect::<Vec<_>>(), expected, "the truth has the samples sent");
    // Before it the same world; after it m1 is elsewhere (the dropout's shift).
    let at = |v: &[(u64, Vec3)], seq: u64| v.iter().find(|(s, _)| *s == seq).unwrap().1;
    assert_eq!(at(&r, 99), at(&plain_r, 99));
    for seq in [150, 200, 299] {
        let moved_mm = (at(&r, seq) - at(&plain_r, seq)).norm();
        assert!(moved_mm > 0.01 && moved_mm < 2.0 * 3f64.sqrt() + 1e-9, "sample {seq}: m1 moved {moved_mm} mm");
    }
}
