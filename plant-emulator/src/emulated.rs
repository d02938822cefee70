//! The emulated hardware: a `control::stage::Stage` (plant, disturbances, seeded noise,
//! extra delay) behind the [`Hardware`] boundary, and the fault injector.

use control::stage::{DelayedInputPlant, Disturbance, Stage, StageConfig, Step};
use ipc_types::EncoderSample;

use crate::adapter::{Hardware, Publish, SampleFilter};
use crate::config::{Config, FaultKind, FaultSection, StepSection};

/// A stage of one of the papers, with or without a brake, fed as a real stage is: each
/// period integrates the input in effect at its start until the next one took over (the
/// exact zero-order hold with a fractional input delay).
pub struct EmulatedStage {
    plant: Plant,
    brake: bool,
    /// The start of the current period, ns (none before the first latch).
    period_start_ns: Option<u64>,
    /// The input in effect at the start of the current period.
    input: Input,
    /// The input that took over inside it, and when.
    change: Option<(Input, u64)>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Input {
    Force(f64),
    Brake,
}

/// One of the two stages; built once and stepped in place, so the size difference of
/// the variants costs nothing.
#[allow(clippy::large_enum_variant)]
enum Plant {
    /// Seed 000: the 8th-order wafer stage.
    Wafer(Stage<DelayedInputPlant<8>>),
    /// Seed 002: the linear-motor stage K/(s(s + Tv)).
    LinearMotor(Stage<DelayedInputPlant<2>>),
}

impl EmulatedStage {
    fn with(plant: Plant, brake: bool) -> Self {
        Self {
            plant,
            brake,
            period_start_ns: None,
            // No loop drives it yet: the safe input.
            input: if brake {
                Input::Brake
            } else {
                Input::Force(0.0)
            },
            change: None,
        }
    }

    /// Integrates the period that ends now: the input in effect, then the change (if any)
    /// from its instant on.
    fn close_period(&mut self, start_ns: u64) {
        let (input, at_ns) = self.change.take().unwrap_or((self.input, start_ns));
        let delay_s = at_ns.saturating_sub(start_ns) as f64 * 1e-9;
        match input {
            // The brake takes every force; on release the stage starts at rest.
            Input::Brake => match &mut self.plant {
                Plant::Wafer(s) => s.hold(),
                Plant::LinearMotor(s) => s.hold(),
            },
            Input::Force(f) => match &mut self.plant {
                Plant::Wafer(s) => s.apply_delayed(f, delay_s),
                Plant::LinearMotor(s) => s.apply_delayed(f, delay_s),
            },
        }
        self.input = input;
    }

    /// Builds the stage of `config`; returns it with its sample time in s.
    pub fn build(config: &Config) -> Result<(Self, f64), String> {
        let s = &config.file.stage;
        let step = |st: Option<StepSection>| {
            st.map(|st| Step {
                at_s: st.at_s,
                value: st.value,
            })
            .unwrap_or_default()
        };
        let stage_config = StageConfig {
            disturbance: Disturbance {
                force_n: step(s.force_disturbance_n),
                output_m: step(s.output_disturbance_m),
            },
            noise_std_m: s.noise_std_m,
            noise_seed: s.noise_seed,
            extra_delay: s.extra_delay,
            t0_s: 0.0,
        };
        match config.file.plant.model.as_str() {
            "seed000" => {
                let model = match &config.model_json {
                    Some(text) => control::models::StageModelFile::from_json(text)
                        .map_err(|e| format!("plant.model_file: {e}"))?,
                    None => control::models::seed000(),
                };
                let period = model.period_s();
                let plant = match &config.perturbed {
                    // The perturbed stage by the file's own discretisation.
                    Some(p) => control::lti::FixedSs::<8>::try_from(&p.plant(period))
                        .and_then(DelayedInputPlant::new)
                        .map_err(|e| format!("plant.perturb: {e}"))?,
                    None => model
                        .delayed_plant()
                        .map_err(|e| format!("plant.model_file: {e}"))?,
                };
                if let Some(r) = config.file.plant.rate_hz {
                    if (r * period - 1.0).abs() > 1e-9 {
                        return Err(format!(
                            "plant.rate_hz: the seed-000 plant is sampled at {} Hz by its model file, got {r}",
                            1.0 / period
                        ));
                    }
                }
                let stage = Stage::new(plant, period, stage_config);
                Ok((Self::with(Plant::Wafer(stage), s.brake_when_safe), period))
            }
            "seed002" => {
                let model = match &config.model_json {
                    Some(text) => control::models::Seed002::from_json(text)
                        .map_err(|e| format!("plant.model_file: {e}"))?,
                    None => control::models::seed002(),
                };
                let period = 1.0 / config.file.plant.rate_hz.unwrap_or(10_000.0);
                let plant = model
                    .delayed_plant(period)
                    .map_err(|e| format!("plant: {e}"))?;
                let stage = Stage::new(plant, period, stage_config);
                Ok((
                    Self::with(Plant::LinearMotor(stage), s.brake_when_safe),
                    period,
                ))
            }
            other => Err(format!("plant.model: unknown model {other:?}")),
        }
    }
}

impl Hardware for EmulatedStage {
    fn latch_m(&mut self, t_ns: u64) -> f64 {
        if let Some(start) = self.period_start_ns.replace(t_ns) {
            self.close_period(start);
        }
        match &mut self.plant {
            Plant::Wafer(s) => s.measure().measured_m,
            Plant::LinearMotor(s) => s.measure().measured_m,
        }
    }

    fn drive(&mut self, force_n: f64, at_ns: u64) {
        self.change = Some((Input::Force(force_n), at_ns));
    }

    fn drive_safe(&mut self, force_n: f64, at_ns: u64) {
        let input = if self.brake {
            Input::Brake
        } else {
            Input::Force(force_n)
        };
        self.change = Some((input, at_ns));
    }
}

/// Applies the configured faults to the samples in their cycle windows.
pub struct FaultInjector {
    faults: Vec<FaultSection>,
    period_us: u64,
}

impl FaultInjector {
    /// The faults of the config, for a plant of period `period_s`.
    pub fn new(faults: Vec<FaultSection>, period_s: f64) -> Self {
        Self {
            faults,
            period_us: (period_s * 1e6).round() as u64,
        }
    }
}

impl SampleFilter for FaultInjector {
    fn filter(&mut self, mut sample: EncoderSample) -> Publish {
        let k = sample.cycle;
        for f in &self.faults {
            let hit = match f.kind {
                FaultKind::Freeze => k == f.from_cycle,
                _ => k >= f.from_cycle && k < f.from_cycle + f.cycles,
            };
            if !hit {
                continue;
            }
            return match f.kind {
                FaultKind::Drop => Publish::Drop,
                FaultKind::Delay => Publish::Late(sample, f.delay_us),
                FaultKind::Nan => {
                    sample.position_m = f64::NAN;
                    Publish::Now(sample)
                }
                FaultKind::Sequence => {
                    sample.cycle = k.wrapping_add(1_000_000);
                    Publish::Now(sample)
                }
                FaultKind::Freeze => Publish::Freeze(sample, f.cycles * self.period_us),
            };
        }
        Publish::Now(sample)
    }
}
