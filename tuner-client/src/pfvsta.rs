//! `tune --law pfvsta`: PFVSTA self-tuned on seed 002's scan (issue 15), from the gains in
//! force (the printed ones of Fig. 6 in simulation): the loop of `control::sta::tuning`,
//! run in the in-process simulation or on a daemon that runs PFVSTA.
//!
//! On the machine each experiment is: a reset of the law (a disable and an enable, so the
//! sensitivities start from the law's known state, its fractional memory included), the
//! tuned parameters on trial under the session's lease, one run of the daemon's named
//! scan, and the trace from the reset to the scan's end cut by the validity rule
//! ([`crate::experiment::cut_scan`]). The sensitivities of e to the tuned parameters come
//! from the trace's e, s and r̈ through the nominal plant, as in simulation. At the end the
//! best gains are offered, and committed with `--commit`; the JSON is that of the ISMC
//! `tune --json` (`iterations[].cost`, `best.cost`).

use std::path::{Path, PathBuf};

use control::any_law::{LawSpec, PfvstaSpec};
use control::ismc::self_tuning::{StepKind, Verdict};
use control::lti::FixedSs;
use control::models::seed002;
use control::sta::sensitivity::{PfvstaParam, Signals, Smoothing};
use control::sta::tuning::{
    Iteration, ScanTuning, SelfTuner, Tuned, TunerConfig, Tuning, nominal_plant, tuned_params,
    tuning_scan, windowed,
};
use ipc_types::{
    ClockKind, GainsRequest, LawKind, ParamSet, RequestKind, ServoState, TraceSample, trace_flags,
};

use crate::experiment::{CutError, Rule, ScanCut, cut_scan};
use crate::ipc::{Axis, idle};
use crate::offline::Recording;
use crate::trials::{Failed, Trials, repeated};

/// β of `tune --law pfvsta` and its `offline` unless given: `control::sta::tuning`'s.
pub const BETA: f64 = 0.5;

/// What `tune --law pfvsta` was asked.
pub struct Options {
    /// Experiments to run.
    pub iterations: usize,
    /// β of the update.
    pub beta: f64,
    /// Sample rate of the simulated loop, Hz (on the machine, the daemon's).
    pub rate_hz: f64,
    /// Print one JSON object.
    pub json: bool,
    /// Commit the best gains at the end.
    pub commit: bool,
    /// Run the experiments in the in-process simulation.
    pub simulate: bool,
    /// The daemon's scan (its only one if `None`).
    pub scan: Option<String>,
    /// Reset the law before each experiment (required on the machine).
    pub reset_law: bool,
    /// The daemon's config, for the law's nominal plant (else seed 002's).
    pub daemon_config: Option<PathBuf>,
}

/// The windowed error of one experiment and its sensitivities to the parameters asked.
type Windowed = (Vec<f64>, Vec<Vec<f64>>);

/// The windowed error of a scan cut from the trace and its sensitivities to `params`,
/// through the nominal `plant`: live and offline alike.
fn windowed_cut(
    cut: &ScanCut,
    spec: &PfvstaSpec,
    period_s: f64,
    plant: &FixedSs<2>,
    params: &[PfvstaParam],
    smoothing: Smoothing,
) -> Result<Windowed, String> {
    let signals = Signals {
        first_tried: cut.first_tried,
        error_m: &cut.e_m,
        sliding: &cut.sliding,
        accel_mps2: &cut.accel_mps2,
    };
    windowed(
        signals,
        &cut.window,
        spec,
        period_s,
        plant,
        params,
        smoothing,
    )
    .map_err(|e| e.to_string())
}

/// Where the experiments run.
trait ScanExperiments {
    /// Runs the scan with `spec`.
    fn run(&mut self, spec: &PfvstaSpec, params: &[PfvstaParam]) -> Result<Windowed, String>;

    /// Ends the session with its best gains: on the machine, offered, and committed if
    /// `commit`; what is in force, in words.
    fn conclude(
        &mut self,
        best: &PfvstaSpec,
        cost: f64,
        commit: bool,
    ) -> Result<Option<String>, String>;
}

struct Simulated {
    tuning: ScanTuning,
    smoothing: Smoothing,
}

impl ScanExperiments for Simulated {
    fn run(&mut self, spec: &PfvstaSpec, params: &[PfvstaParam]) -> Result<Windowed, String> {
        let m = self
            .tuning
            .measure(spec, params, self.smoothing)
            .map_err(|e| e.to_string())?;
        Ok((m.e_m, m.columns))
    }

    fn conclude(&mut self, _: &PfvstaSpec, _: f64, _: bool) -> Result<Option<String>, String> {
        Ok(None)
    }
}

/// `spec` on the wire: every parameter (those the envelope gives no range keep their
/// configured values, so a sweep or a tuning moves only its own).
fn trial_set(spec: &PfvstaSpec) -> ParamSet {
    let pairs = PfvstaParam::ALL.iter().map(|p| (p.name(), p.get(spec)));
    // The law's eight parameters, each a name of the law's.
    ParamSet::of(LawKind::Pfvsta as u32, pairs).unwrap_or(ParamSet::EMPTY)
}

/// The scan experiment on a running daemon.
struct Live {
    trials: Trials,
    scan: Option<String>,
    period_s: f64,
    plant_waits: bool,
    /// The nominal plant the sensitivities run through, and its K̄ (the command per
    /// acceleration 1/K̄ stands in for the mass in the validity rule's momentum).
    plant: FixedSs<2>,
    k_nominal: f64,
    smoothing: Smoothing,
}

impl Live {
    fn attempt(&mut self, spec: &PfvstaSpec, params: &[PfvstaParam]) -> Result<Windowed, Failed> {
        self.trials.begin()?;
        let result = self.collect(spec, params);
        self.trials.tap.collecting = false;
        if let Err(Failed::Disturbed(_)) = &result {
            // A scan cut short runs on: the next reset waits for its end.
            let name = self.trials.axis.name.clone();
            self.trials
                .tap
                .wait_for(&name, "end of the scan", |s| {
                    s.flags & trace_flags::PROFILE_ACTIVE == 0
                })
                .map_err(Failed::Fatal)?;
        }
        result
    }

    fn collect(&mut self, spec: &PfvstaSpec, params: &[PfvstaParam]) -> Result<Windowed, Failed> {
        let set = trial_set(spec);
        let reply = self.trials.trial(set)?;
        let Trials { axis, tap, .. } = &mut self.trials;
        let (_, start) = axis
            .command(RequestKind::Scan, 0.0, self.scan.as_deref(), &mut || {
                tap.pump()
            })
            .map_err(|e| Failed::Fatal(format!("scan refused: {e}")))?;
        let (period_s, plant_waits, mass) = (self.period_s, self.plant_waits, 1.0 / self.k_nominal);
        let ended = |s: &TraceSample| {
            s.cycle > start && s.flags & (trace_flags::PROFILE_ACTIVE | trace_flags::MISSED) == 0
        };
        let cut: ScanCut = self.trials.take(&set, ended, |buf| {
            cut_scan(buf, reply.effective_cycle, reply.version, |v| {
                Rule::new(period_s, plant_waits, mass, v)
            })
        })?;
        windowed_cut(
            &cut,
            spec,
            self.period_s,
            &self.plant,
            params,
            self.smoothing,
        )
        .map_err(Failed::Fatal)
    }
}

impl ScanExperiments for Live {
    fn run(&mut self, spec: &PfvstaSpec, params: &[PfvstaParam]) -> Result<Windowed, String> {
        repeated(|| self.attempt(spec, params))
    }

    fn conclude(
        &mut self,
        best: &PfvstaSpec,
        cost: f64,
        commit: bool,
    ) -> Result<Option<String>, String> {
        self.trials
            .conclude(trial_set(best), cost, commit)
            .map(Some)
    }
}

/// The law the daemon of `axis` runs with its gains in force, and the experiments on it.
fn on_the_machine(
    axis_name: &str,
    o: &Options,
    nominal_k: f64,
    cfg: &TunerConfig,
    law: PfvstaSpec,
) -> Result<(PfvstaSpec, Live, String), String> {
    if !o.reset_law {
        return Err("tune --law pfvsta needs --reset-law on the machine: the sensitivities start from the law's state at its reset (its fractional memory), and the axis must be braked while disabled".into());
    }
    let axis = Axis::connect(axis_name)?;
    let st = axis.status_now()?;
    let kind = st.law().map_err(|e| format!("axis {axis_name}: {e}"))?.0;
    if kind != LawKind::Pfvsta {
        return Err(format!(
            "axis {axis_name}: the daemon runs {}, not PFVSTA",
            st.law_name()
        ));
    }
    if st.state != ServoState::Enabled as u32 {
        return Err(format!(
            "axis {axis_name} is {}: enable it first (tuner-client enable)",
            ServoState::name_of(st.state)
        ));
    }
    let in_force = axis.gains(GainsRequest::get(), &mut idle)?.params;
    let start = with_params(law, &in_force);
    let period_s = 1.0 / st.rate_hz;
    let live = Live {
        trials: Trials::open(axis, true)?,
        scan: o.scan.clone(),
        period_s,
        plant_waits: st.clock == ClockKind::Lockstep as u32,
        plant: nominal_plant(&seed002(), period_s).map_err(|e| e.to_string())?,
        k_nominal: nominal_k,
        smoothing: cfg.smoothing,
    };
    let where_ = format!(
        "{} over IPC at {} Hz",
        ClockKind::name_of(st.clock),
        st.rate_hz
    );
    Ok((start, live, where_))
}

/// The PFVSTA law of a daemon config file.
fn law_of(path: &Path) -> Result<PfvstaSpec, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    law_in(&text, path)
}

/// The PFVSTA law of the daemon config `text`, read from `path`.
fn law_in(text: &str, path: &Path) -> Result<PfvstaSpec, String> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let cfg = servo_daemon::config::parse(text, &path.display().to_string(), dir)
        .map_err(|e| e.to_string())?;
    match cfg.file.law {
        LawSpec::Pfvsta(spec) => Ok(spec),
        law => Err(format!(
            "{}: the daemon runs {}, not PFVSTA",
            path.display(),
            law.name()
        )),
    }
}

/// The Fig. 6 gains of seed 002.
fn printed() -> Result<PfvstaSpec, String> {
    match seed002().fig6_printed["PFVSTA"] {
        LawSpec::Pfvsta(s) => Ok(s),
        _ => Err("the seed-002 model file's PFVSTA gains are not PFVSTA's".into()),
    }
}

/// `spec` with every parameter `set` names.
fn with_params(spec: PfvstaSpec, set: &ParamSet) -> PfvstaSpec {
    PfvstaParam::ALL.into_iter().fold(spec, |spec, p| {
        set.get(p.name()).map_or(spec, |v| p.with(spec, v))
    })
}

/// `offline` for a PFVSTA recording: every trial of a tuning session cut from the recorded
/// trace ([`cut_scan`]) and put through the same update from the same state, so the table
/// is the live tuner's; the law from `daemon_config`, else the config the recording holds.
pub fn offline(
    rec: Recording,
    beta: f64,
    daemon_config: Option<&Path>,
    json: bool,
) -> Result<(), String> {
    let law = match (daemon_config, &rec.daemon_config) {
        (Some(p), _) => law_of(p)?,
        (None, Some((path, text))) => law_in(text, Path::new(path))?,
        (None, None) => printed()?,
    };
    let period_s = 1.0 / rec.rate_hz()?;
    let plant_waits = rec.plant_waits();
    let cfg = TunerConfig {
        beta,
        ..TunerConfig::default()
    };
    let plant = nominal_plant(&seed002(), period_s).map_err(|e| e.to_string())?;
    let mass = 1.0 / law.nominal.k;
    let repeated = rec.repeated_trials();
    let trace = &rec.trace;
    let mut tuner: Option<SelfTuner> = None;
    let mut rows = Vec::new();
    // Every stretch of one gains version on trial is a candidate experiment.
    let mut end = 0;
    for seg in trace.chunk_by(|a, b| a.gains_version == b.gains_version) {
        end += seg.len();
        let (v, c) = (seg[0].gains_version, seg[0].cycle);
        if seg[0].flags & trace_flags::TRIAL == 0 || Recording::run_again(&repeated, v, c) {
            continue;
        }
        let Some(set) = rec.gains.get(&v) else {
            eprintln!(
                "tuner-client: gains version {v}: not in the recording's gains stream; skipped"
            );
            continue;
        };
        let spec = with_params(law, set);
        let tuner = tuner.get_or_insert_with(|| SelfTuner::new(cfg, tuned_params(&spec)));
        let rule = |v| Rule::new(period_s, plant_waits, mass, v);
        let m = cut_scan(&trace[..end], c, v, rule).and_then(|cut| {
            let params = tuner.params();
            windowed_cut(&cut, &spec, period_s, &plant, &params, cfg.smoothing)
                .map_err(CutError::Invalid)
        });
        match m {
            Ok((e, columns)) => rows.push(tuner.observe(spec, &e, columns)),
            Err(CutError::Incomplete(why)) => {
                eprintln!(
                    "tuner-client: gains version {v} (from cycle {c}): not an experiment: {why}"
                )
            }
            Err(e) => {
                eprintln!("tuner-client: gains version {v} (from cycle {c}): skipped: {e}")
            }
        }
    }
    let Some(tuner) = tuner.filter(|_| !rows.is_empty()) else {
        return Err(
            "no PFVSTA tuning experiment in the recording (trial gains followed by a scan)".into(),
        );
    };
    if json {
        println!("{}", serde_json::json!({ "iterations": rows }));
    } else {
        let tuned: Vec<Tuned> = tuned_params(&rows[0].tried);
        print_table(&rows, &tuned);
        let (best, cost) = tuner.best().unwrap_or((rows[0].tried, f64::INFINITY));
        println!(
            "best: {}, J = {cost:.5e} m²",
            serde_json::to_string(&best).map_err(|e| e.to_string())?
        );
    }
    Ok(())
}

/// Where the experiments of a session run, and what it starts from.
struct Setup {
    /// The gains in force (the printed ones in simulation).
    start: PfvstaSpec,
    exp: Box<dyn ScanExperiments>,
    /// Where, in words.
    where_: String,
    cfg: TunerConfig,
}

/// The experiments `o` asks for.
fn setup(axis_name: &str, o: &Options) -> Result<Setup, String> {
    if !(o.rate_hz.is_finite() && o.rate_hz > 0.0) {
        return Err(format!(
            "--rate must be a positive rate in Hz, got {}",
            o.rate_hz
        ));
    }
    if !(o.beta > 0.0 && o.beta <= 1.0) {
        return Err(format!("--beta must be in (0, 1], got {}", o.beta));
    }
    if o.commit && o.simulate {
        return Err("--commit commits on the daemon: not with --simulate".into());
    }
    let law = match &o.daemon_config {
        Some(p) => law_of(p)?,
        None => printed()?,
    };
    let cfg = TunerConfig {
        beta: o.beta,
        ..TunerConfig::default()
    };
    if o.simulate {
        let tuning =
            ScanTuning::new(&seed002(), tuning_scan(1.0 / o.rate_hz)).map_err(|e| e.to_string())?;
        let sim = Simulated {
            tuning,
            smoothing: cfg.smoothing,
        };
        let where_ = format!("simulated seed-002 scan at {} Hz", o.rate_hz);
        return Ok(Setup {
            start: law,
            exp: Box::new(sim),
            where_,
            cfg,
        });
    }
    let (start, live, where_) = on_the_machine(axis_name, o, law.nominal.k, &cfg, law)?;
    Ok(Setup {
        start,
        exp: Box::new(live),
        where_,
        cfg,
    })
}

/// Runs the tuning and prints it.
pub fn tune(axis_name: &str, o: &Options) -> Result<(), String> {
    let Setup {
        start,
        mut exp,
        where_,
        cfg,
    } = setup(axis_name, o)?;
    let scan = tuning_scan(1.0 / o.rate_hz);
    let tuned = tuned_params(&start);
    let result = tuning(exp.as_mut(), start, &tuned, &cfg, o.iterations)
        .map_err(|e| format!("PFVSTA tuning, {where_}: {e}"))?;
    let in_force = exp.conclude(&result.best, result.best_cost, o.commit)?;
    if o.json {
        println!(
            "{}",
            serde_json::json!({
                "axis": axis_name,
                "law": "pfvsta",
                "experiments": where_,
                "rate_hz": o.simulate.then_some(o.rate_hz),
                "scan": o.simulate.then_some(scan),
                "config": cfg,
                "tuned": tuned,
                "iterations": result.iterations,
                "best": {"gains": result.best, "cost": result.best_cost},
                "committed": o.commit,
                "in_force": in_force,
            })
        );
    } else {
        println!("PFVSTA self-tuning, {where_}, β = {}:", o.beta);
        print_table(&result.iterations, &tuned);
        println!(
            "best: {}, J = {:.5e} m²",
            serde_json::to_string(&result.best).map_err(|e| e.to_string())?,
            result.best_cost
        );
        if let Some(m) = in_force {
            println!("{m}");
        }
    }
    Ok(())
}

/// `iterations` experiments of the self-tuning loop from `start` on `exp`, with a progress
/// bar.
fn tuning(
    exp: &mut dyn ScanExperiments,
    start: PfvstaSpec,
    tuned: &[Tuned],
    cfg: &TunerConfig,
    iterations: usize,
) -> Result<Tuning, String> {
    let pb = crate::sweep::bar(iterations, "tuning");
    let result = control::sta::tuning::tune(
        start,
        tuned,
        cfg,
        iterations,
        |spec, params| exp.run(spec, params),
        |r| {
            pb.set_message(format!("J {:.4e}", r.cost));
            pb.inc(1);
        },
    );
    pb.finish_and_clear();
    result
}

/// What `sweep --law pfvsta` was asked beside the experiments.
pub struct SweepOptions {
    /// The parameter along x and its values.
    pub x: (PfvstaParam, Vec<f64>),
    /// The parameter along y and its values.
    pub y: (PfvstaParam, Vec<f64>),
    /// Output folder.
    pub out: PathBuf,
}

/// `NAME=A:B:N`: a parameter and its values.
pub fn parse_axis(s: &str) -> Result<(PfvstaParam, Vec<f64>), String> {
    let (name, range) = s
        .split_once('=')
        .ok_or_else(|| format!("{s:?}: expected NAME=A:B:N, e.g. k1=10:3300:8"))?;
    let names: Vec<&str> = PfvstaParam::ALL.iter().map(|p| p.name()).collect();
    let param = PfvstaParam::ALL
        .into_iter()
        .find(|p| p.name() == name)
        .ok_or_else(|| format!("{name:?}: PFVSTA has {}", names.join(", ")))?;
    Ok((param, crate::sweep::parse_range(range)?))
}

/// J over a grid of two parameters (the others as in force), and the tuning path from the
/// gains in force projected onto them (`o.iterations` experiments; none for 0): a PNG,
/// sweep.csv and sweep.json in the output folder.
pub fn sweep(axis_name: &str, o: &Options, s: &SweepOptions) -> Result<(), String> {
    let Setup {
        start,
        mut exp,
        where_,
        cfg,
    } = setup(axis_name, o)?;
    let ((xp, xs), (yp, ys)) = (&s.x, &s.y);
    if xp == yp {
        return Err(format!("--x and --y are both {}", xp.name()));
    }
    std::fs::create_dir_all(&s.out).map_err(|e| format!("{}: {e}", s.out.display()))?;
    let pb = crate::sweep::bar(xs.len() * ys.len(), "grid");
    let mut cost = vec![vec![f64::NAN; ys.len()]; xs.len()];
    let mut csv = format!("{},{},cost_m2\n", xp.name(), yp.name());
    for (i, &x) in xs.iter().enumerate() {
        for (j, &y) in ys.iter().enumerate() {
            let spec = xp.with(yp.with(start, y), x);
            let (e, _) = exp.run(&spec, &[])?;
            cost[i][j] = e.iter().map(|e| e * e).sum();
            csv += &format!("{x},{y},{:e}\n", cost[i][j]);
            pb.set_message(format!("{x:.4} {y:.4} J {:.3e}", cost[i][j]));
            pb.inc(1);
        }
    }
    pb.finish_and_clear();
    let rows = match o.iterations {
        0 => Vec::new(),
        n => tuning(exp.as_mut(), start, &tuned_params(&start), &cfg, n)?.iterations,
    };
    let point = |r: &Iteration| (xp.get(&r.tried), yp.get(&r.tried));
    let accepted = |r: &&Iteration| r.verdict == Verdict::Accepted;
    let path = crate::plot::Path {
        accepted: rows.iter().filter(accepted).map(point).collect(),
        rejected: rows.iter().filter(|r| !accepted(r)).map(point).collect(),
        best: rows.iter().rfind(accepted).map(point),
    };
    let (bi, bj) = crate::sweep::argmin(&cost);
    let least = serde_json::json!({xp.name(): xs[bi], yp.name(): ys[bj], "cost": cost[bi][bj]});
    let summary = serde_json::json!({
        "law": "pfvsta",
        "experiments": where_,
        "start": start,
        "grid_min": least,
        "path": rows,
        "config": cfg,
    });
    let write = |name: &str, text: &str| {
        let p = s.out.join(name);
        std::fs::write(&p, text).map_err(|e| format!("{}: {e}", p.display()))
    };
    write("sweep.csv", &csv)?;
    write("sweep.json", &format!("{summary:#}\n"))?;
    let paths = match rows.is_empty() {
        true => Vec::new(),
        false => vec![path],
    };
    crate::plot::fig5(
        &crate::plot::Grid {
            x: xs,
            y: ys,
            labels: (xp.name(), yp.name()),
            cost: &cost,
        },
        &paths,
        None,
        &format!(
            "PFVSTA: J({}, {}) over the scan, {where_} (blue low, red high); × start, ○ best",
            xp.name(),
            yp.name()
        ),
        &s.out.join("sweep.png"),
    )
    .map_err(|e| format!("sweep.png: {e}"))?;
    println!(
        "J({}, {}) over {} × {} experiments, {where_}: least J = {:.4e} m² at {} = {}, {} = {}",
        xp.name(),
        yp.name(),
        xs.len(),
        ys.len(),
        cost[bi][bj],
        xp.name(),
        xs[bi],
        yp.name(),
        ys[bj]
    );
    if let Some(b) = rows.iter().rfind(accepted) {
        println!(
            "tuning from the gains in force: best J = {:.4e} m² after {} experiments",
            b.cost,
            rows.len()
        );
    }
    println!("wrote {}/sweep.png, sweep.csv, sweep.json", s.out.display());
    Ok(())
}

/// One row per experiment: J, the verdict, the step and the tuned parameters tried.
fn print_table(rows: &[Iteration], tuned: &[Tuned]) {
    let names: String = tuned
        .iter()
        .map(|t| format!(" {:>12}", t.param.name()))
        .collect();
    println!(
        "{:>3} {:>12} {:>8} {:>4}{names}",
        "k", "J [m²]", "verdict", "step"
    );
    for r in rows {
        let values: String = tuned
            .iter()
            .map(|t| format!(" {:>12.4}", t.param.get(&r.tried)))
            .collect();
        let step = match r.kind {
            StepKind::GaussNewton => "GN",
            StepKind::LevenbergMarquardt => "LM",
        };
        let verdict = match r.verdict {
            Verdict::Accepted => "accept",
            Verdict::Rejected => "reject",
        };
        println!(
            "{:>3} {:>12.5e} {verdict:>8} {step:>4}{values}",
            r.k, r.cost
        );
    }
}
