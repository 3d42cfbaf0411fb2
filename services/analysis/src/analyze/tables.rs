//! The tables of the analysis (the layouts of the paper's Tables II/III and IV, plus lock,
//! residual and e/f statistics), computed once and rendered as Markdown, CSV, JSON and HTML.

use magtrack_physics::rotation::EulerZxz;
use magtrack_physics::stats::Summary;
use magtrack_physics::structure::{StructureFile, triplet_angles};
use magtrack_physics::{Estimate, Mat3, Status};
use serde::Serialize;

use super::Analysis;
use super::chunks::Pass;
use crate::track::structure_of;

/// Mean, variance and RSD of one structure quantity over the locked 15-parameter samples.
#[derive(Debug, Clone, Serialize)]
pub struct StructureRow {
    /// Machine name with unit (`m1_mam2`).
    pub name: &'static str,
    /// As the paper writes it (`|m1|`).
    pub symbol: &'static str,
    /// Unit.
    pub unit: &'static str,
    /// Samples (locked, non-singular M).
    pub count: usize,
    /// Mean μ.
    pub mean: Option<f64>,
    /// Unbiased variance σ².
    pub variance: Option<f64>,
    /// σ/|μ|.
    pub rsd: Option<f64>,
}

/// Mean and standard deviation of one 9-parameter quantity.
#[derive(Debug, Clone, Serialize)]
pub struct PoseRow {
    /// Machine name with unit (`rx_mm`).
    pub name: &'static str,
    /// As the paper writes it.
    pub symbol: &'static str,
    /// Unit.
    pub unit: &'static str,
    /// Locked samples.
    pub count: usize,
    /// Mean (angles: of the unwrapped series, wrapped back to (−π, π]).
    pub mean: Option<f64>,
    /// Standard deviation (angles: of the unwrapped series).
    pub std_dev: Option<f64>,
}

/// Lock, residual and skipped statistics of one pass.
#[derive(Debug, Clone, Serialize)]
pub struct PassStats {
    /// 15 or 9.
    pub parameters: u8,
    /// Input samples.
    pub samples: usize,
    /// Status 0.
    pub locked: usize,
    /// Status 1: no acceptable solution.
    pub no_lock: usize,
    /// Status 2: not fitted (skipped).
    pub invalid: usize,
    /// Samples where a fresh lock was adopted (the first, after a gap or a lost lock).
    pub acquisitions: usize,
    /// A locked sample followed by a fresh lock or by no lock.
    pub lock_losses: usize,
    /// Median RMS residual of the locked samples, nT.
    pub residual_median_nt: Option<f64>,
    /// 95th percentile of the same, nT.
    pub residual_p95_nt: Option<f64>,
    /// Mean LM iterations of the locked samples.
    pub iterations_mean: Option<f64>,
    /// Chunk boundaries.
    pub seams: usize,
    /// Seams where the later chunk was relabelled (twin).
    pub seams_relabelled: usize,
    /// Seams where D does not continue (9 parameters, different minima).
    pub seams_discontinuous: usize,
}

/// Median, 95th percentile and mean of e or f.
#[derive(Debug, Clone, Serialize)]
pub struct Spread {
    /// Samples with a value.
    pub count: usize,
    /// Median.
    pub median: Option<f64>,
    /// 95th percentile (linear interpolation).
    pub p95: Option<f64>,
    /// Mean.
    pub mean: Option<f64>,
}

/// e and f of the 15-parameter pass against the median ⟨R⟩ (paper eq. 6).
#[derive(Debug, Clone, Serialize)]
pub struct PrecisionStats {
    /// Anisotropy e = λ1/λ3 − 1.
    pub e: Spread,
    /// Scale f = √((λ1² + λ2² + λ3²)/3) − 1.
    pub f: Spread,
}

/// ⟨R⟩ as identified, and as configured.
#[derive(Debug, Clone, Serialize)]
pub struct Structures {
    /// Element-wise median of the R⁽ⁿ⁾: the 9-parameter pass uses it.
    pub median: StructureFile,
    /// Mean of the R⁽ⁿ⁾ (the paper's choice).
    pub mean: StructureFile,
    /// The configuration's assembly.
    pub configured: StructureFile,
    /// Each magnet's cylinder axis as identified with ⟨R⟩ (empty: the identification failed).
    pub axes: Vec<AxisRow>,
}

/// What the identification said of one magnet's cylinder axis.
#[derive(Debug, Clone, Serialize)]
pub struct AxisRow {
    /// "m1" or "m2".
    pub magnet: &'static str,
    /// The axis's angle from the magnet's moment, degrees (0 where undetermined).
    pub tilt_deg: f64,
    /// Its standard deviation, degrees (absent where undetermined).
    pub tilt_sd_deg: Option<f64>,
    /// The samples' motion determined it.
    pub determined: bool,
    /// Significant (over 3 sd): the 9-parameter pass uses it; else the moment's direction.
    pub used: bool,
}

/// Every table, as `tables.json` holds them.
#[derive(Debug, Clone, Serialize)]
pub struct Tables {
    /// "magtrack-analysis".
    pub format: &'static str,
    /// 1.
    pub version: u32,
    /// The input, as described.
    pub input: String,
    /// Input samples.
    pub samples: usize,
    /// Time of the last sample minus the first, s.
    pub duration_s: f64,
    /// Tables II/III: the 15-parameter pass.
    pub structure_15: Vec<StructureRow>,
    /// ⟨R⟩.
    pub structure: Structures,
    /// Table IV: the 9-parameter pass.
    pub pose_9: Vec<PoseRow>,
    /// Lock statistics, 15 then 9 parameters.
    pub tracking: Vec<PassStats>,
    /// e, f.
    pub precision: PrecisionStats,
}

/// The Table II/III quantities of one R: |m1|, |m2|, |D|, α, β, γ, R11, R12, R22, R13, R23, R33.
fn structure_quantities(r: &Mat3) -> [f64; 12] {
    let a = triplet_angles(r);
    let m2 = Mat3::column(r, 2).norm();
    let d = Mat3::column(r, 1).norm();
    [
        r[(0, 0)],
        m2,
        d,
        a.alpha_rad,
        a.beta_rad,
        a.gamma_rad,
        r[(0, 0)],
        r[(0, 1)],
        r[(1, 1)],
        r[(0, 2)],
        r[(1, 2)],
        r[(2, 2)],
    ]
}

const STRUCTURE_NAMES: [(&str, &str, &str); 12] = [
    ("m1_mam2", "|m1|", "mA·m²"),
    ("m2_mam2", "|m2|", "mA·m²"),
    ("d_mm", "|D|", "mm"),
    ("alpha_rad", "α", "rad"),
    ("beta_rad", "β", "rad"),
    ("gamma_rad", "γ", "rad"),
    ("r11_mam2", "R11", "mA·m²"),
    ("r12_mm", "R12", "mm"),
    ("r22_mm", "R22", "mm"),
    ("r13_mam2", "R13", "mA·m²"),
    ("r23_mam2", "R23", "mA·m²"),
    ("r33_mam2", "R33", "mA·m²"),
];

const POSE_NAMES: [(&str, &str, &str); 9] = [
    ("rx_mm", "r_x", "mm"),
    ("ry_mm", "r_y", "mm"),
    ("rz_mm", "r_z", "mm"),
    ("bx_uT", "B_geo-x", "µT"),
    ("by_uT", "B_geo-y", "µT"),
    ("bz_uT", "B_geo-z", "µT"),
    ("theta_mrad", "θ", "mrad"),
    ("phi_mrad", "φ", "mrad"),
    ("psi_mrad", "ψ", "mrad"),
];

/// The z-x-z Euler angles (θ, φ, ψ) of each sample, rad, φ and ψ unwrapped along the series.
pub fn euler_series(estimates: &[Estimate]) -> Vec<Option<[f64; 3]>> {
    let mut last: Option<[f64; 3]> = None;
    estimates
        .iter()
        .map(|e| {
            if e.status != Status::Locked {
                return None;
            }
            let a = EulerZxz::from_rotation(&e.rotation);
            let mut v = [a.theta_rad, a.phi_rad, a.psi_rad];
            if let Some(prev) = last {
                for i in 1..3 {
                    v[i] = unwrap(v[i], prev[i]);
                }
            }
            last = Some(v);
            Some(v)
        })
        .collect()
}

/// `angle` plus the multiple of 2π that brings it nearest to `previous`.
fn unwrap(angle: f64, previous: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    angle + tau * ((previous - angle) / tau).round()
}

/// `angle` in (−π, π].
fn wrap(angle: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    let a = angle - tau * (angle / tau).round();
    if a <= -std::f64::consts::PI { a + tau } else { a }
}

/// The `p` quantile (0..=1) of sorted values, linear interpolation between closest ranks.
pub fn quantile(sorted: &[f64], p: f64) -> Option<f64> {
    let n = sorted.len();
    if n == 0 {
        return None;
    }
    let h = p.clamp(0.0, 1.0) * (n - 1) as f64;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    Some(sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo]))
}

fn spread(mut values: Vec<f64>) -> Spread {
    values.retain(|v| v.is_finite());
    values.sort_by(f64::total_cmp);
    let count = values.len();
    Spread {
        count,
        median: quantile(&values, 0.5),
        p95: quantile(&values, 0.95),
        mean: (count > 0).then(|| values.iter().sum::<f64>() / count as f64),
    }
}

fn pass_stats(pass: &Pass) -> PassStats {
    let e = &pass.estimates;
    let locked: Vec<&Estimate> = e.iter().filter(|e| e.status == Status::Locked).collect();
    let count = |s: Status| e.iter().filter(|e| e.status == s).count();
    let lock_losses = e
        .windows(2)
        .filter(|w| w[0].status == Status::Locked && (w[1].acquired || w[1].status == Status::NoLock))
        .count();
    let residuals = spread(locked.iter().map(|e| e.report.rms_ut * 1e3).collect());
    PassStats {
        parameters: e.first().map_or(0, |e| e.parameters),
        samples: e.len(),
        locked: locked.len(),
        no_lock: count(Status::NoLock),
        invalid: count(Status::InvalidSample),
        acquisitions: e.iter().filter(|e| e.acquired).count(),
        lock_losses,
        residual_median_nt: residuals.median,
        residual_p95_nt: residuals.p95,
        iterations_mean: (!locked.is_empty())
            .then(|| locked.iter().map(|e| f64::from(e.report.iterations)).sum::<f64>() / locked.len() as f64),
        seams: pass.seams.len(),
        seams_relabelled: pass.seams.iter().filter(|s| s.relabelled).count(),
        seams_discontinuous: pass.seams.iter().filter(|s| !s.continuous).count(),
    }
}

impl Tables {
    /// Every table of `analysis`.
    pub fn compute(analysis: &Analysis) -> Self {
        let rs: Vec<[f64; 12]> =
            analysis.pass15.estimates.iter().filter_map(structure_of).map(|r| structure_quantities(&r)).collect();
        let structure_15 = STRUCTURE_NAMES
            .iter()
            .enumerate()
            .map(|(i, (name, symbol, unit))| {
                let values: Vec<f64> = rs.iter().map(|q| q[i]).collect();
                let s = Summary::of(&values);
                StructureRow {
                    name,
                    symbol,
                    unit,
                    count: values.len(),
                    mean: s.map(|s| s.mean),
                    variance: s.map(|s| s.variance),
                    rsd: s.map(|s| s.rsd),
                }
            })
            .collect();

        let nine = &analysis.pass9.estimates;
        let euler = euler_series(nine);
        let pose_values: Vec<[f64; 9]> = nine
            .iter()
            .zip(&euler)
            .filter_map(|(e, a)| {
                let a = (*a)?;
                let (r, b) = (e.pose.r_mm, e.pose.b_geo_ut);
                Some([r.x, r.y, r.z, b.x, b.y, b.z, a[0] * 1e3, a[1] * 1e3, a[2] * 1e3])
            })
            .collect();
        let pose_9 = POSE_NAMES
            .iter()
            .enumerate()
            .map(|(i, (name, symbol, unit))| {
                let values: Vec<f64> = pose_values.iter().map(|q| q[i]).collect();
                let s = Summary::of(&values);
                let angle = i >= 7;
                PoseRow {
                    name,
                    symbol,
                    unit,
                    count: values.len(),
                    mean: s.map(|s| if angle { wrap(s.mean * 1e-3) * 1e3 } else { s.mean }),
                    std_dev: s.map(|s| s.std_dev()),
                }
            })
            .collect();

        let ef = &analysis.ef;
        let first = analysis.rows.first().map_or(0.0, |r| r.t_s);
        let last = analysis.rows.last().map_or(0.0, |r| r.t_s);
        Tables {
            format: "magtrack-analysis",
            version: 1,
            input: analysis.source.clone(),
            samples: analysis.rows.len(),
            duration_s: last - first,
            structure_15,
            structure: Structures {
                median: analysis.median.to_file(Some("median"), Some(rs.len() as u64)),
                mean: analysis.mean.to_file(Some("mean"), Some(rs.len() as u64)),
                configured: magtrack_physics::Structure::new(analysis.configured).to_file(Some("configured"), None),
                axes: analysis
                    .axes
                    .iter()
                    .flat_map(|axes| axes.iter().zip(["m1", "m2"]))
                    .map(|(a, magnet)| AxisRow {
                        magnet,
                        tilt_deg: a.tilt_deg,
                        tilt_sd_deg: a.tilt_sd_deg,
                        determined: a.determined,
                        used: a.significant,
                    })
                    .collect(),
            },
            pose_9,
            tracking: vec![pass_stats(&analysis.pass15), pass_stats(&analysis.pass9)],
            precision: PrecisionStats {
                e: spread(ef.iter().filter_map(|v| v.map(|p| p.e)).collect()),
                f: spread(ef.iter().filter_map(|v| v.map(|p| p.f)).collect()),
            },
        }
    }

    /// Every table in display form, in report order.
    pub fn grid(&self) -> Vec<Grid> {
        let mut out = Vec::new();
        out.push(Grid {
            id: "structure_15",
            title: "Structure from the 15-parameter pass (layout of Tables II/III)".into(),
            note: format!(
                "Mean, variance and RSD = σ/|μ| over the {} locked samples with a non-singular M = (m1, D, m2); \
                 α, β, γ and R_ij from the QR of each M (paper eq. 1, Appendix).",
                self.structure_15.first().map_or(0, |r| r.count)
            ),
            header: ["parameter", "unit", "variance", "mean", "RSD"].map(String::from).to_vec(),
            rows: self
                .structure_15
                .iter()
                .map(|r| vec![text(r.symbol), text(r.unit), num(r.variance), num(r.mean), num(r.rsd)])
                .collect(),
        });
        let s = &self.structure;
        let entry = |f: &StructureFile| [f.r11_mam2, f.r12_mm, f.r22_mm, f.r13_mam2, f.r23_mam2, f.r33_mam2];
        let (median, mean, configured) = (entry(&s.median), entry(&s.mean), entry(&s.configured));
        out.push(Grid {
            id: "structure",
            title: "⟨R⟩: the structure the 9-parameter pass uses (median) and alternatives".into(),
            note: "Element-wise median (used, robust) and mean (the paper's) of the R⁽ⁿ⁾; the configured \
                   assembly for comparison."
                .into(),
            header: ["entry", "unit", "median", "mean", "configured"].map(String::from).to_vec(),
            rows: STRUCTURE_NAMES[6..]
                .iter()
                .enumerate()
                .map(|(i, (_, symbol, unit))| {
                    vec![text(symbol), text(unit), Cell::Num(median[i]), Cell::Num(mean[i]), Cell::Num(configured[i])]
                })
                .collect(),
        });
        if !s.axes.is_empty() {
            let yes = |b: bool| text(if b { "yes" } else { "no" });
            out.push(Grid {
                id: "axes",
                title: "The magnets' cylinder axes, identified with ⟨R⟩".into(),
                note: "Each axis's angle from its magnet's moment and its standard deviation, identified over at most \
                       1000 locked samples with every sample's pose (magtrack_physics::identify). Used by the \
                       9-parameter pass where it exceeds 3 sd; otherwise the moment's direction (an axial disk's \
                       rule)."
                    .into(),
                header: ["magnet", "tilt (°)", "sd (°)", "determined", "used"].map(String::from).to_vec(),
                rows: s
                    .axes
                    .iter()
                    .map(|a| {
                        vec![text(a.magnet), Cell::Num(a.tilt_deg), num(a.tilt_sd_deg), yes(a.determined), yes(a.used)]
                    })
                    .collect(),
            });
        }
        out.push(Grid {
            id: "pose_9",
            title: "Pose from the 9-parameter pass (layout of Table IV)".into(),
            note: "Mean and standard deviation over the locked samples; z-x-z Euler angles U = Rz(φ)·Rx(θ)·Rz(ψ), \
                   φ and ψ unwrapped along the series (the mean is wrapped back to (−π, π]). Under motion the \
                   standard deviations measure the motion, not the precision (the paper's Table IV is static)."
                .into(),
            header: ["parameter", "unit", "mean", "st.dev."].map(String::from).to_vec(),
            rows: self.pose_9.iter().map(|r| vec![text(r.symbol), text(r.unit), num(r.mean), num(r.std_dev)]).collect(),
        });
        let [t15, t9] = [&self.tracking[0], &self.tracking[1]];
        let int = |f: fn(&PassStats) -> usize| vec![Cell::Int(f(t15) as u64), Cell::Int(f(t9) as u64)];
        let real = |f: fn(&PassStats) -> Option<f64>| vec![num(f(t15)), num(f(t9))];
        let rows: Vec<(&str, Vec<Cell>)> = vec![
            ("samples", int(|t| t.samples)),
            ("locked (status 0)", int(|t| t.locked)),
            ("no lock (status 1)", int(|t| t.no_lock)),
            ("skipped: invalid sample (status 2)", int(|t| t.invalid)),
            ("acquisitions (fresh locks)", int(|t| t.acquisitions)),
            ("lock losses", int(|t| t.lock_losses)),
            ("residual median (nT)", real(|t| t.residual_median_nt)),
            ("residual p95 (nT)", real(|t| t.residual_p95_nt)),
            ("iterations mean", real(|t| t.iterations_mean)),
            ("chunk seams", int(|t| t.seams)),
            ("seams relabelled", int(|t| t.seams_relabelled)),
            ("seams discontinuous", int(|t| t.seams_discontinuous)),
        ];
        out.push(Grid {
            id: "tracking",
            title: "Lock, residual and skipped samples".into(),
            note: "Residual: RMS over the 3K field components of the locked samples. A lock loss is a locked \
                   sample followed by a fresh lock or by no lock."
                .into(),
            header: ["quantity", "15 parameters", "9 parameters"].map(String::from).to_vec(),
            rows: rows
                .into_iter()
                .map(|(name, cells)| {
                    let mut row = vec![text(name)];
                    row.extend(cells);
                    row
                })
                .collect(),
        });
        let p = &self.precision;
        out.push(Grid {
            id: "precision",
            title: "Precision e, f of the 15-parameter pass against the median ⟨R⟩ (paper eq. 6)".into(),
            note: "B = M⟨R⟩⁻¹ with singular values λ1 ≥ λ2 ≥ λ3: e = λ1/λ3 − 1, f = √((λ1² + λ2² + λ3²)/3) − 1; \
                   both 0 for a rigid rotation."
                .into(),
            header: ["quantity", "samples", "median", "p95", "mean"].map(String::from).to_vec(),
            rows: [("e", &p.e), ("f", &p.f)]
                .into_iter()
                .map(|(n, s)| vec![text(n), Cell::Int(s.count as u64), num(s.median), num(s.p95), num(s.mean)])
                .collect(),
        });
        out
    }

    /// All tables as one Markdown document.
    pub fn to_markdown(&self) -> String {
        let mut md = format!(
            "# magtrack analysis: tables\n\nInput: {} — {} samples over {:.3} s.\n",
            self.input, self.samples, self.duration_s
        );
        for g in self.grid() {
            md.push_str(&format!("\n## {}\n\n{}\n\n", g.title, g.note));
            md.push_str(&format!("| {} |\n", g.header.join(" | ")));
            md.push_str(&format!("|{}\n", "---|".repeat(g.header.len())));
            for row in &g.rows {
                let cells: Vec<String> = row.iter().map(|c| c.display().replace('|', "\\|")).collect();
                md.push_str(&format!("| {} |\n", cells.join(" | ")));
            }
        }
        md
    }
}

/// One table cell.
#[derive(Debug, Clone)]
pub enum Cell {
    /// Text as is.
    Text(String),
    /// A count.
    Int(u64),
    /// A number: full precision in CSV, four significant digits for display.
    Num(f64),
    /// No value (too few samples).
    Empty,
}

fn text(s: &str) -> Cell {
    Cell::Text(s.to_owned())
}

fn num(v: Option<f64>) -> Cell {
    v.filter(|v| !v.is_nan()).map_or(Cell::Empty, Cell::Num)
}

impl Cell {
    /// For Markdown and HTML: four significant digits, scientific outside [1e-3, 1e5).
    pub fn display(&self) -> String {
        match self {
            Cell::Text(s) => s.clone(),
            Cell::Int(i) => i.to_string(),
            Cell::Empty => "—".into(),
            Cell::Num(v) => significant(*v, 4),
        }
    }

    /// For CSV: the shortest text that reads back as the same f64.
    pub fn exact(&self) -> String {
        match self {
            Cell::Text(s) => s.clone(),
            Cell::Int(i) => i.to_string(),
            Cell::Empty => String::new(),
            Cell::Num(v) => v.to_string(),
        }
    }
}

/// `v` to `digits` significant digits.
pub fn significant(v: f64, digits: usize) -> String {
    if v == 0.0 || !v.is_finite() {
        return v.to_string();
    }
    let magnitude = v.abs().log10().floor();
    if (-3.0..5.0).contains(&magnitude) {
        let decimals = (digits as f64 - 1.0 - magnitude).max(0.0) as usize;
        format!("{v:.decimals$}")
    } else {
        format!("{v:.prec$e}", prec = digits - 1)
    }
}

/// A table ready to render.
#[derive(Debug, Clone)]
pub struct Grid {
    /// File stem of its CSV and HTML anchor.
    pub id: &'static str,
    /// Heading.
    pub title: String,
    /// What the numbers are.
    pub note: String,
    /// Column names.
    pub header: Vec<String>,
    /// Cells, row by row.
    pub rows: Vec<Vec<Cell>>,
}

impl Grid {
    /// The table as CSV.
    pub fn write_csv(&self, w: &mut dyn std::io::Write) -> anyhow::Result<()> {
        let mut out = csv::Writer::from_writer(w);
        out.write_record(&self.header)?;
        for row in &self.rows {
            out.write_record(row.iter().map(Cell::exact))?;
        }
        out.flush()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn helpers() {
        assert_eq!(significant(2.6661, 4), "2.666");
        assert_eq!(significant(0.0251, 4), "0.02510");
        assert_eq!(significant(8.621e-10, 4), "8.621e-10");
        assert_eq!(significant(2279.04, 4), "2279");
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0, 5.0], 0.5), Some(3.0));
        assert_eq!(quantile(&[1.0, 2.0], 0.95), Some(1.95));
        assert!((unwrap(-3.1, 3.1) - (-3.1 + std::f64::consts::TAU)).abs() < 1e-15);
        assert!((wrap(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
    }
}
