//! tuner-client: the operator's tool for a servo axis: status, the control-plane commands,
//! the live gains, and self-tuning of the ISMC gains κ, ε (seed 000, Section 4) on the
//! machine, in simulation, or from a recording.

mod experiment;
mod identify;
mod ipc;
mod lease;
mod live;
mod measure;
mod offline;
mod pfvsta;
mod plot;
mod status;
mod sweep;
mod trials;
mod tuning;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use control::ismc::wafer_exchange::WaferExchange;
use control::ismc::{IsmcGains, IsmcMode};
use indicatif::{ProgressBar, ProgressStyle};
use ipc_types::{GainsOp, GainsRequest, LawKind, LawMode, RequestKind, ServoState};

use experiment::{Experiment, LawKnowledge, Shape, Simulated};
use ipc::{Axis, idle};

/// Shows the status of a servo axis, sends it control-plane commands and tunes its gains.
#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    /// The axis.
    #[arg(long, global = true, default_value = "wafer-x")]
    axis: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print the daemon's status: the first one published after this call (≈ 10 Hz), so
    /// that it shows what a command just before did.
    Status {
        /// As one JSON object (with --watch: one per line).
        #[arg(long)]
        json: bool,
        /// Keep printing each new status (≈ 10 Hz) on one connection, until Ctrl-C or
        /// --count: for a dashboard or a script that polls, at no cost to the axis.
        #[arg(long)]
        watch: bool,
        /// With --watch: stop after this many.
        #[arg(long, requires = "watch")]
        count: Option<u64>,
    },
    /// Disabled -> Enabled.
    Enable,
    /// Enabled -> Disabled (safe command).
    Disable,
    /// Faulted -> Disabled.
    Reset,
    /// Move to a position with a named profile of the daemon's config.
    Move {
        /// Target, m.
        #[arg(long, allow_negative_numbers = true)]
        to: f64,
        /// Profile name (the daemon's `default` if absent).
        #[arg(long)]
        profile: Option<String>,
    },
    /// Run a scan of the daemon's config: forth and back from the setpoint.
    Scan {
        /// The scan's name (the daemon's only one if absent).
        #[arg(long)]
        profile: Option<String>,
    },
    /// Run one move or scan on an Enabled axis at rest and report what it cost: the error
    /// per phase, J, missed cycles, late commands and the command delay, and for ISMC the
    /// κ/ε limit at the measured delay beside the zero-delay one.
    Measure {
        /// Move to this position, m.
        #[arg(long, allow_negative_numbers = true, required_unless_present = "scan")]
        to: Option<f64>,
        /// The move's profile (the daemon's `default` if absent).
        #[arg(long, requires = "to")]
        profile: Option<String>,
        /// Run this scan of the daemon's config instead of a move.
        #[arg(long, conflicts_with = "to")]
        scan: Option<String>,
        /// Cycles at rest after the reference that belong to it (default: the
        /// wafer-exchange experiment's window after a move, none after a scan).
        #[arg(long)]
        settle_cycles: Option<u64>,
        /// The daemon's config, for the κ/ε limit (the shipped seed-000 model if absent).
        #[arg(long)]
        daemon_config: Option<PathBuf>,
        /// As one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Ask the daemon to output its safe command and exit.
    Shutdown,
    /// Read or set the ISMC gains κ, ε of the running loop.
    Gains {
        #[command(subcommand)]
        op: GainsCommand,
    },
    /// Self-tune κ, ε by Gauss-Newton: each iteration runs the wafer-exchange move on the
    /// daemon with trial gains (held under a lease this tool renews: if it stops, the
    /// daemon goes back to the committed gains), takes the error over the performance
    /// window from the trace, and pushes the update. At the end the best gains are offered
    /// to the daemon, and committed with --commit; without it the committed gains come back
    /// and `gains commit` commits the offer later.
    Tune {
        /// Commit the best gains at the end (persisted by the daemon, in its history).
        #[arg(long)]
        commit: bool,
        /// Experiments to run.
        #[arg(long, default_value_t = 15)]
        iterations: usize,
        /// β, the damping of the update (0 < β ≤ 1; 0.4 for ISMC, 0.5 for PFVSTA).
        #[arg(long)]
        beta: Option<f64>,
        /// Starting gains KAPPA,EPS (the daemon's current ones if absent).
        #[arg(long)]
        from: Option<String>,
        /// Print the iterations as one JSON object.
        #[arg(long)]
        json: bool,
        /// The law: ismc (the wafer exchange), or pfvsta (seed 002's scan).
        #[arg(long, value_enum, default_value_t = TuneLaw::Ismc)]
        law: TuneLaw,
        /// Sample rate of the simulated PFVSTA loop, Hz.
        #[arg(long, default_value_t = 10_000.0)]
        rate: f64,
        /// The daemon's scan PFVSTA is tuned on (its only one if absent).
        #[arg(long)]
        scan: Option<String>,
        #[command(flatten)]
        setup: Setup,
    },
    /// J(κ, ε) over a grid of experiments and the tuning paths of several starting points
    /// (seed 000, Fig. 5), or for PFVSTA J over any two of its parameters (--x, --y) and the
    /// tuning path from the gains in force: a PNG contour, CSV and JSON in DIR.
    Sweep {
        /// The law: ismc (κ, ε, the wafer exchange), or pfvsta (--x and --y, the scan).
        #[arg(long, value_enum, default_value_t = TuneLaw::Ismc)]
        law: TuneLaw,
        /// PFVSTA: the parameter along x and its grid, NAME=A:B:N (e.g. k1=10:3300:8).
        #[arg(long, required_if_eq("law", "pfvsta"))]
        x: Option<String>,
        /// PFVSTA: the parameter along y and its grid, NAME=A:B:N (e.g. a=0.3:1:8).
        #[arg(long, required_if_eq("law", "pfvsta"))]
        y: Option<String>,
        /// PFVSTA: the sample rate of the simulated loop, Hz.
        #[arg(long, default_value_t = 10_000.0)]
        rate: f64,
        /// PFVSTA: the daemon's scan (its only one if absent).
        #[arg(long)]
        scan: Option<String>,
        /// κ grid A:B:N, N.
        #[arg(long, default_value = sweep::KAPPA_GRID)]
        kappa: String,
        /// ε grid A:B:N, m/s.
        #[arg(long, default_value = sweep::EPS_GRID)]
        eps: String,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Starting points KAPPA,EPS of the tuning paths.
        #[arg(long, num_args = 1.., default_values = sweep::FIG5_STARTS)]
        starts: Vec<String>,
        /// Iterations per path (PFVSTA: 0 for none).
        #[arg(long, default_value_t = 15)]
        iterations: usize,
        /// β, the damping of the update (0.4 for ISMC, 0.5 for PFVSTA).
        #[arg(long)]
        beta: Option<f64>,
        #[command(flatten)]
        setup: Setup,
    },
    /// Measure the plant's frequency response in closed loop on an Enabled axis at rest (a
    /// multisine or sweep added to the command by the daemon), fit the seed-000 model structure to it,
    /// and write the model file, the FRF and Bode plots into --out; or the same estimate from
    /// a recording of one (--from), bit for bit.
    Identify {
        /// The band F1:F2, Hz.
        #[arg(long, required_unless_present = "from")]
        band: Option<String>,
        /// Peak force of the excitation, N (the daemon's [excitation] max_peak_n bounds it).
        #[arg(long, default_value_t = 20.0)]
        amplitude: f64,
        /// Periods averaged (one more is played first and left out: the transient).
        #[arg(long, default_value_t = 64)]
        periods: u32,
        /// Samples per period (default: half a second of the loop's rate).
        #[arg(long)]
        period_samples: Option<u32>,
        /// Random phases (multisine) or a linear sweep through the band once per period
        /// (sweep: the same flat lines at about half the crest factor).
        #[arg(long, value_enum, default_value_t = identify::Signal::Multisine)]
        signal: identify::Signal,
        /// Seed of the multisine's phases.
        #[arg(long, default_value_t = 16)]
        seed: u64,
        /// Estimate from this recording instead of exciting the axis.
        #[arg(long, conflicts_with = "band")]
        from: Option<PathBuf>,
        /// The model file the loop runs: the fit starts from its plant and the written model
        /// keeps its controller (the shipped seed-000 file if absent).
        #[arg(long)]
        model: Option<PathBuf>,
        /// Output folder: model.json, identify.json, frf.csv, bode.png, sensitivity.png.
        #[arg(long)]
        out: Option<PathBuf>,
        /// As one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// The updates the live tuner computed from the experiments in a recording (the same
    /// cutting of the trace, the same model, the same tuner state from the first one on).
    Offline {
        /// Recordings (rotated parts in order).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// β, as given to `tune`.
        #[arg(long)]
        beta: Option<f64>,
        /// The daemon's config (else the one stored in the recording, else the shipped model).
        #[arg(long)]
        daemon_config: Option<PathBuf>,
        /// Print the iterations as one JSON object.
        #[arg(long)]
        json: bool,
        /// Tune from a recording with damaged chunks without them (else it is an error).
        #[arg(long)]
        skip_damaged: bool,
    },
}

/// Which law `tune` tunes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum TuneLaw {
    /// κ, ε of the ISMC (seed 000).
    Ismc,
    /// k1, a, h1, h2 of PFVSTA (seed 002).
    Pfvsta,
}

/// Where the experiments run and what the tuner knows of the law.
#[derive(Debug, Args)]
struct Setup {
    /// Run the experiments in the in-process simulation instead of on the daemon.
    #[arg(long)]
    simulate: bool,
    /// The daemon's config, for its law and model file (else the shipped seed-000 model
    /// and the default ISMC).
    #[arg(long)]
    daemon_config: Option<PathBuf>,
    /// The daemon's move profile for the experiment (its `default` if absent).
    #[arg(long)]
    profile: Option<String>,
    /// Disable and enable the loop before each experiment, resetting the law's state, so
    /// that every experiment starts as the simulation does. Only on an axis held by a brake
    /// while disabled (the emulator's `brake_when_safe`).
    #[arg(long)]
    reset_law: bool,
}

#[derive(Debug, Subcommand)]
enum GainsCommand {
    /// Print the gains in force, their version, the cycle they took effect and the
    /// committed version (a trial, if one is in force, falls back to it).
    Get {
        /// As one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Commit parameters of the law (`NAME=VALUE ...`; ISMC: --kappa, --eps): the daemon
    /// checks them against its envelope, applies them at a cycle boundary without resetting
    /// the law, and keeps them across restarts; the others keep the values in force.
    Set {
        #[command(flatten)]
        gains: GainsArgs,
    },
    /// Try parameters for a while: the daemon withdraws them when the lease ends (or the
    /// guard trips) and the committed gains come back.
    Try {
        #[command(flatten)]
        gains: GainsArgs,
        /// How long, ms (at most the daemon's tuning.lease_max_ms).
        #[arg(long, default_value_t = 5000)]
        lease_ms: u32,
    },
    /// End the trial in force now.
    Release,
    /// Commit the gains the last tuning session offered.
    Commit,
    /// List every commit: version, gains, J where a tune found them, when, which tool.
    History {
        /// As one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Commit again earlier gains: those of --to VERSION (0: the config's), else the commit
    /// before the last.
    Rollback {
        /// The version to go back to.
        #[arg(long)]
        to: Option<u64>,
    },
}

/// The gains of a set or a try.
#[derive(Debug, Args)]
struct GainsArgs {
    /// The law's parameters by name, `h1_base=60` (`gains get` lists them).
    params: Vec<String>,
    /// ISMC's κ, N (the same as kappa=K).
    #[arg(long, allow_negative_numbers = true)]
    kappa: Option<f64>,
    /// ISMC's ε, m/s (the same as eps=E).
    #[arg(long, allow_negative_numbers = true)]
    eps: Option<f64>,
    /// Take them even past the κ/ε stability bound of the daemon's envelope (the loop
    /// will chatter; the status says so while they are in force).
    #[arg(long)]
    past_stability_limit: bool,
}

impl GainsArgs {
    fn request(&self, op: GainsOp) -> Result<GainsRequest, String> {
        let flags = match self.past_stability_limit {
            true => ipc_types::gains_flags::PAST_STABILITY_LIMIT,
            false => 0,
        };
        let mut pairs: Vec<(&str, f64)> = [("kappa", self.kappa), ("eps", self.eps)]
            .into_iter()
            .filter_map(|(n, v)| v.map(|v| (n, v)))
            .collect();
        for a in &self.params {
            let bad = || format!("{a:?}: a parameter is NAME=VALUE, e.g. h1_base=60");
            let (name, value) = a.split_once('=').ok_or_else(bad)?;
            pairs.push((name, value.trim().parse().map_err(|_| bad())?));
        }
        if pairs.is_empty() {
            return Err("name a parameter: NAME=VALUE (`gains get` lists them)".into());
        }
        // The daemon's law names and checks them.
        let params = ipc_types::ParamSet::of(0, pairs)?;
        Ok(GainsRequest {
            flags,
            ..GainsRequest::with_params(op, params)
        })
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tuner-client: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: &Cli) -> Result<(), String> {
    let (kind, target, profile) = match &cli.command {
        Command::Status { json, watch, count } => {
            let axis = Axis::connect(&cli.axis)?;
            if *watch {
                let mut left = count.unwrap_or(u64::MAX);
                return axis.watch_status(|s| {
                    status::print(&cli.axis, s, *json);
                    left -= 1;
                    left > 0
                });
            }
            status::print(&cli.axis, &axis.status_now()?, *json);
            return Ok(());
        }
        Command::Enable => (RequestKind::Enable, 0.0, None),
        Command::Disable => (RequestKind::Disable, 0.0, None),
        Command::Reset => (RequestKind::ResetFault, 0.0, None),
        Command::Shutdown => (RequestKind::Shutdown, 0.0, None),
        Command::Move { to, profile } => (RequestKind::Move, *to, profile.as_deref()),
        Command::Scan { profile } => (RequestKind::Scan, 0.0, profile.as_deref()),
        Command::Measure {
            to,
            profile,
            scan,
            settle_cycles,
            daemon_config,
            json,
        } => {
            let reference = match (to, scan) {
                (Some(to_m), _) => measure::Reference::Move {
                    to_m: *to_m,
                    profile: profile.clone(),
                },
                (None, name) => measure::Reference::Scan {
                    name: name.clone().unwrap_or_default(),
                },
            };
            return measure(
                &cli.axis,
                &reference,
                *settle_cycles,
                daemon_config.as_deref(),
                *json,
            );
        }
        Command::Gains { op } => return gains(&Axis::connect(&cli.axis)?, op),
        Command::Identify {
            band,
            amplitude,
            periods,
            period_samples,
            signal,
            seed,
            from,
            model,
            out,
            json,
        } => {
            let source = match model {
                Some(p) => std::fs::read_to_string(p)
                    .map_err(|e| format!("--model {}: {e}", p.display()))?,
                None => control::models::SEED000_JSON.to_string(),
            };
            let (trace, rate_hz) = match (from, band) {
                (Some(path), _) => identify::read_recording(path)?,
                (None, Some(band)) => {
                    let req = identify::Request {
                        band_hz: identify::parse_band(band).map_err(|e| format!("--band: {e}"))?,
                        peak_n: *amplitude,
                        periods: *periods,
                        period_samples: *period_samples,
                        signal: *signal,
                        seed: *seed,
                    };
                    identify::run_live(&Axis::connect(&cli.axis)?, &req)?
                }
                (None, None) => return Err("identify needs --band or --from".into()),
            };
            let id = identify::analyse(&trace, rate_hz, &source)?;
            return identify::report(&id, out.as_ref(), *json);
        }
        Command::Tune {
            iterations,
            beta,
            from,
            json,
            law,
            rate,
            scan,
            setup,
            commit,
        } => {
            if *law == TuneLaw::Pfvsta {
                if from.is_some() || setup.profile.is_some() {
                    return Err("tune --law pfvsta starts from the gains in force and runs the daemon's scan (--scan NAME): --from and --profile are ISMC's".into());
                }
                return pfvsta::tune(
                    &cli.axis,
                    &pfvsta::Options {
                        iterations: *iterations,
                        beta: beta.unwrap_or(pfvsta::BETA),
                        rate_hz: *rate,
                        json: *json,
                        commit: *commit,
                        simulate: setup.simulate,
                        scan: scan.clone(),
                        reset_law: setup.reset_law,
                        daemon_config: setup.daemon_config.clone(),
                    },
                );
            }
            let opts = TuneOptions {
                iterations: *iterations,
                beta: beta.unwrap_or(tuning::BETA),
                from: from.as_deref(),
                json: *json,
                commit: *commit,
            };
            return tune(&cli.axis, &opts, setup);
        }
        Command::Sweep {
            law,
            x,
            y,
            rate,
            scan,
            kappa,
            eps,
            out,
            starts,
            iterations,
            beta,
            setup,
        } => {
            if *law == TuneLaw::Pfvsta {
                let axis = |a: &Option<String>, flag: &str| {
                    pfvsta::parse_axis(a.as_deref().unwrap_or_default())
                        .map_err(|e| format!("{flag} {e}"))
                };
                let o = pfvsta::Options {
                    iterations: *iterations,
                    beta: beta.unwrap_or(pfvsta::BETA),
                    rate_hz: *rate,
                    json: false,
                    commit: false,
                    simulate: setup.simulate,
                    scan: scan.clone(),
                    reset_law: setup.reset_law,
                    daemon_config: setup.daemon_config.clone(),
                };
                let s = pfvsta::SweepOptions {
                    x: axis(x, "--x")?,
                    y: axis(y, "--y")?,
                    out: out.clone(),
                };
                return pfvsta::sweep(&cli.axis, &o, &s);
            }
            if x.is_some() || y.is_some() {
                return Err(
                    "--x and --y are PFVSTA's (--law pfvsta); ISMC's grid is --kappa, --eps".into(),
                );
            }
            let sweep = sweep::Sweep {
                kappas: sweep::parse_range(kappa).map_err(|e| format!("--kappa {e}"))?,
                epss: sweep::parse_range(eps).map_err(|e| format!("--eps {e}"))?,
                starts: starts
                    .iter()
                    .map(|s| sweep::parse_gains(s).map_err(|e| format!("--starts {e}")))
                    .collect::<Result<_, _>>()?,
                iterations: *iterations,
                beta: beta.unwrap_or(tuning::BETA),
            };
            let (mut exp, knowledge, where_) = experiments(&cli.axis, setup)?;
            return sweep::run(exp.as_mut(), &knowledge, &sweep, &where_, out);
        }
        Command::Offline {
            files,
            beta,
            daemon_config,
            json,
            skip_damaged,
        } => {
            let rec = offline::Recording::read_all(files, *skip_damaged)?;
            if rec.law.as_deref() == Some("pfvsta") {
                let beta = beta.unwrap_or(pfvsta::BETA);
                return pfvsta::offline(rec, beta, daemon_config.as_deref(), *json);
            }
            let knowledge = daemon_config.as_deref().map(knowledge_from).transpose()?;
            let rows = offline::offline(
                rec,
                knowledge,
                &WaferExchange::default(),
                beta.unwrap_or(tuning::BETA),
            )?;
            if *json {
                println!("{}", serde_json::json!({ "iterations": rows }));
            } else {
                tuning::print_table(&rows);
            }
            return Ok(());
        }
    };
    let axis = Axis::connect(&cli.axis)?;
    println!("{}", axis.command(kind, target, profile, &mut idle)?.0);
    Ok(())
}

fn gains(axis: &Axis, op: &GainsCommand) -> Result<(), String> {
    let req = match op {
        GainsCommand::Get { .. } => GainsRequest::get(),
        GainsCommand::History { json } => return history(axis, *json),
        GainsCommand::Set { gains } => gains.request(GainsOp::Set)?,
        GainsCommand::Try { gains, lease_ms } => GainsRequest {
            lease_ms: *lease_ms,
            ..gains.request(GainsOp::Try)?
        },
        GainsCommand::Release => GainsRequest::of(GainsOp::Release),
        GainsCommand::Commit => GainsRequest::of(GainsOp::Commit),
        GainsCommand::Rollback { to } => GainsRequest {
            version: to.unwrap_or(u64::MAX),
            ..GainsRequest::of(GainsOp::Rollback)
        },
    };
    let op_name = GainsOp::try_from(req.op).map_or("?", |o| o.name());
    let r = axis.gains(req.by(&format!("tuner-client gains {op_name}")), &mut idle)?;
    let name = &axis.name;
    match op {
        GainsCommand::Get { json: true } => {
            // The parameters by name at the top, beside what says which gains they are.
            let mut v = serde_json::json!({"axis": name, "law": LawKind::name_of(r.params.law), "version": r.version, "effective_cycle": r.effective_cycle, "committed_version": r.committed_version, "trial": r.trial == 1});
            for (n, x) in r.params.iter() {
                v[n] = x.into();
            }
            println!("{v}")
        }
        GainsCommand::Get { json: false } => {
            let trial = match r.trial {
                1 => format!(" (on trial; committed v{})", r.committed_version),
                _ => String::new(),
            };
            println!(
                "axis {name} ({}): {}  version {}{trial}  since cycle {}",
                LawKind::name_of(r.params.law),
                ipc::show(&r.params),
                r.version,
                r.effective_cycle
            )
        }
        _ => println!("{}", ipc::reason(&r.message)),
    }
    Ok(())
}

/// `gains history`: every entry, one request each.
fn history(axis: &Axis, json: bool) -> Result<(), String> {
    let mut rows = Vec::new();
    loop {
        let req = GainsRequest {
            version: rows.len() as u64,
            ..GainsRequest::of(GainsOp::History)
        };
        let r = axis.gains(req, &mut idle)?;
        if rows.len() >= r.entries as usize {
            break;
        }
        rows.push(r.entry);
    }
    if json {
        let rows: Vec<_> = rows
            .iter()
            .map(|e| {
                let mut v = serde_json::json!({"version": e.version, "cost": e.cost.is_finite().then_some(e.cost), "unix_time_ns": e.unix_time_ns, "tool": ipc_types::get_str(&e.tool), "past_limit": e.past_limit == 1});
                for (n, x) in e.params.iter() {
                    v[n] = x.into();
                }
                v
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({"axis": axis.name, "history": rows})
        );
        return Ok(());
    }
    if rows.is_empty() {
        println!(
            "axis {}: no commits: the config's gains are in force",
            axis.name
        );
    }
    for e in &rows {
        let cost = match e.cost.is_finite() {
            true => format!("J {:.4e} m²", e.cost),
            false => "J -".into(),
        };
        println!(
            "v{:<5} {}  {cost:<16} unix {:.0} s  {}",
            e.version,
            ipc::show(&e.params),
            e.unix_time_ns as f64 / 1e9,
            ipc_types::get_str(&e.tool)
        );
    }
    Ok(())
}

/// `measure`: the reference on the axis, then its measures (and the κ/ε limit for ISMC).
fn measure(
    axis: &str,
    reference: &measure::Reference,
    settle_cycles: Option<u64>,
    daemon_config: Option<&std::path::Path>,
    json: bool,
) -> Result<(), String> {
    let axis = Axis::connect(axis)?;
    let st = axis.status_now()?;
    let period_s = 1.0 / st.rate_hz;
    let settle = settle_cycles.unwrap_or(match reference {
        measure::Reference::Move { .. } => WaferExchange::default().window_samples(period_s) as u64,
        measure::Reference::Scan { .. } => 0,
    });
    let ismc = matches!(st.law(), Ok((LawKind::Ismc, _)));
    let late_after_ns = (st.clock != ipc_types::ClockKind::Lockstep as u32)
        .then(|| (period_s * 1e9).round() as u64);
    let m = measure::run(axis, reference, settle, late_after_ns)?;
    let limit = match ismc {
        true => {
            let k = daemon_config
                .map(knowledge_from)
                .transpose()?
                .unwrap_or_else(LawKnowledge::shipped);
            Some((
                k.kappa_over_eps_limit(0.0)?,
                k.kappa_over_eps_limit(m.mean_command_delay_us.unwrap_or(0.0) * 1e-6)?,
            ))
        }
        false => None,
    };
    if json {
        let mut v = serde_json::to_value(&m).map_err(|e| e.to_string())?;
        if let Some((zero, at)) = limit {
            v["kappa_over_eps_limit"] =
                serde_json::json!({ "zero_delay": zero, "at_mean_delay": at });
        }
        println!("{v}");
        return Ok(());
    }
    let nm = |s: Option<control::scan::ErrorStats>| {
        s.map_or("-".to_string(), |s| {
            format!("{:.2} nm (max {:.2})", s.rms_m * 1e9, s.max_m * 1e9)
        })
    };
    println!(
        "{} cycles: J = {:.4e} m² over {}, max |e| {:.2} nm",
        m.cycles,
        m.cost_m2,
        m.cost_over,
        m.max_abs_error_m * 1e9
    );
    println!(
        "RMS e: idle {}, accel/decel {}, constant velocity {}, settle {}",
        nm(m.phases.idle),
        nm(m.phases.accel_decel),
        nm(m.phases.constant_velocity),
        nm(m.phases.settle)
    );
    match (
        m.late_commands,
        m.mean_command_delay_us,
        m.max_command_delay_us,
    ) {
        (Some(late), Some(mean), Some(max)) => println!(
            "missed {}, late commands {late}, command delay mean {mean:.1} µs, max {max:.1} µs",
            m.missed
        ),
        _ => println!(
            "missed {} (lockstep: every command applied at its sample)",
            m.missed
        ),
    }
    if let Some((zero, at)) = limit {
        let f = |l: Option<f64>| l.map_or("none stable".to_string(), |l| format!("{l:.0} N·s/m"));
        println!(
            "κ/ε limit: {} at zero delay, {} at the mean delay",
            f(zero),
            f(at)
        );
    }
    Ok(())
}

fn knowledge_from(path: &std::path::Path) -> Result<LawKnowledge, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    LawKnowledge::from_daemon_config(&text, path.parent().unwrap_or(std::path::Path::new(".")))
        .map_err(|e| format!("{}: {e}", path.display()))
}

/// The experiments of `setup`: simulated, or on the daemon of `axis` (which must be
/// Enabled and run an ISMC), with what the tuner knows of the law and a word for where.
fn experiments(
    axis: &str,
    setup: &Setup,
) -> Result<(Box<dyn Experiment>, LawKnowledge, String), String> {
    let mut knowledge = match &setup.daemon_config {
        Some(p) => knowledge_from(p)?,
        None => LawKnowledge::shipped(),
    };
    let exp = WaferExchange::default();
    if setup.simulate {
        let sim = Simulated {
            knowledge: knowledge.clone(),
            exp,
        };
        return Ok((Box::new(sim), knowledge, "simulation".into()));
    }
    let axis = Axis::connect(axis)?;
    let st = axis.status_now()?;
    // The mode is the daemon's, whatever the config file given says.
    let mode = match st.law().map_err(|e| format!("axis {}: {e}", axis.name))? {
        (LawKind::Ismc, LawMode::Pd) => IsmcMode::Pd,
        (LawKind::Ismc, LawMode::Pid) => IsmcMode::Pid,
        (LawKind::Ismc, LawMode::Smc) => IsmcMode::Smc,
        _ => {
            return Err(format!(
                "axis {}: the daemon runs {}: only ISMC has gains to tune",
                axis.name,
                st.law_name()
            ));
        }
    };
    knowledge.spec.mode = mode;
    if st.state != ServoState::Enabled as u32 {
        return Err(format!(
            "axis {} is {}: enable it first (tuner-client enable)",
            axis.name,
            ServoState::name_of(st.state)
        ));
    }
    let clock = ipc_types::ClockKind::name_of(st.clock);
    let shape = Shape::of(
        &exp,
        1.0 / st.rate_hz,
        st.clock == ipc_types::ClockKind::Lockstep as u32,
        knowledge.model.mass_kg(),
    );
    let live = live::Live::new(
        axis,
        st.rate_hz,
        shape,
        exp,
        setup.profile.clone(),
        setup.reset_law,
    )?;
    Ok((Box::new(live), knowledge, format!("{clock} over IPC")))
}

/// What `tune` was asked.
struct TuneOptions<'a> {
    iterations: usize,
    beta: f64,
    from: Option<&'a str>,
    json: bool,
    commit: bool,
}

fn tune(axis_name: &str, o: &TuneOptions, setup: &Setup) -> Result<(), String> {
    if o.commit && setup.simulate {
        return Err("--commit commits on the daemon: not with --simulate".into());
    }
    let start = match o.from {
        Some(s) => sweep::parse_gains(s).map_err(|e| format!("--from {e}"))?,
        None if setup.simulate => IsmcGains::new(40.0, 0.02).map_err(|e| e.0)?,
        None => {
            let r = Axis::connect(axis_name)?.gains(GainsRequest::get(), &mut idle)?;
            ipc::ismc_gains(&r.params)?
        }
    };
    let (mut exp, knowledge, where_) = experiments(axis_name, setup)?;
    let cfg = tuning::config(o.beta)?;
    let pb = ProgressBar::new(o.iterations as u64);
    pb.set_style(
        ProgressStyle::with_template("tuning [{bar:40}] {pos}/{len} {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let rows = tuning::tune(
        exp.as_mut(),
        tuning::Tuning::new(&knowledge, cfg)?,
        start,
        o.iterations,
        |r| {
            pb.set_message(format!(
                "κ {:.2} ε {:.5} J {:.4e}",
                r.tried.kappa(),
                r.tried.eps(),
                r.cost
            ));
            pb.inc(1);
        },
    )?;
    pb.finish_and_clear();
    let best = tuning::best(&rows).ok_or("no experiment was accepted")?;
    let in_force = exp.conclude(best.tried, best.cost, o.commit)?;
    if o.json {
        println!(
            "{}",
            serde_json::json!({
                "axis": axis_name,
                "experiments": where_,
                "config": cfg,
                "iterations": rows,
                "best": {"kappa": best.tried.kappa(), "eps": best.tried.eps(), "cost": best.cost},
                "committed": o.commit,
                "in_force": in_force,
            })
        );
    } else {
        println!("self-tuning of axis {axis_name}, {where_}, β = {}:", o.beta);
        tuning::print_table(&rows);
        if let Some(m) = in_force {
            println!("{m}");
        }
    }
    Ok(())
}
