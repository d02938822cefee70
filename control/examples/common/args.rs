//! The flags the seed-002 examples share. Each example takes the ones it names: a flag it
//! does not take is refused like an unknown one.

/// What the flags set.
pub struct Args {
    /// `--rate`: the loop's rate, 10000 or 5000 Hz (the paper's two).
    pub rate_hz: f64,
    /// `--noise-m`: the measurement noise's σ, m.
    pub noise_std_m: f64,
    /// `--json`: one JSON object instead of the tables.
    pub json: bool,
    /// `--no-step` clears it: the step input disturbance.
    pub step: bool,
    /// `--iterations`: experiments of a tuning.
    pub iterations: usize,
}

/// The flags of `std::env::args`, each of which must be in `takes`.
pub fn parse(takes: &[&str]) -> Result<Args, String> {
    let mut args = Args {
        rate_hz: 10_000.0,
        noise_std_m: 1e-8,
        json: false,
        step: true,
        iterations: 30,
    };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        if !takes.contains(&a.as_str()) {
            return Err(format!("unknown argument {a} (takes {})", takes.join(", ")));
        }
        let mut value = |name: &str| -> Result<f64, String> {
            let v = it.next().ok_or(format!("{name} needs a value"))?;
            v.parse().map_err(|_| format!("{name}: not a number: {v}"))
        };
        match a.as_str() {
            "--json" => args.json = true,
            "--no-step" => args.step = false,
            "--rate" => args.rate_hz = value("--rate")?,
            "--noise-m" => args.noise_std_m = value("--noise-m")?,
            "--iterations" => args.iterations = value("--iterations")? as usize,
            other => return Err(format!("unknown argument {other}")),
        }
    }
    if args.rate_hz != 10_000.0 && args.rate_hz != 5_000.0 {
        return Err(format!("--rate takes 10000 or 5000, got {}", args.rate_hz));
    }
    Ok(args)
}
