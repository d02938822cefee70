//! The drive: a CiA 402 state machine in cyclic synchronous torque around the seed-000
//! wafer stage or the seed-002 linear motor, stepped once per drive cycle (a SYNC0 pulse, or
//! without DC a process-data frame: one period of the stage).

use control::stage::{Disturbance, Plant, Stage, StageConfig, Step};

use crate::coe::{Dictionary, RATED_TORQUE_MNM};

/// Modes of operation 0x6060: cyclic synchronous torque.
pub const MODE_CST: u8 = 10;

/// The drive's CiA 402 states (statusword values, with "voltage enabled" where it is).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Switch on disabled.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on.
    SwitchedOn,
    /// Operation enabled: the torque is applied.
    OperationEnabled,
    /// Quick stop active.
    QuickStopActive,
    /// Fault.
    Fault,
}

impl State {
    /// The statusword bits of the state.
    pub fn statusword(self) -> u16 {
        match self {
            State::SwitchOnDisabled => 0x0040,
            State::ReadyToSwitchOn => 0x0021,
            State::SwitchedOn => 0x0033,
            State::OperationEnabled => 0x0037,
            State::QuickStopActive => 0x0017,
            State::Fault => 0x0008,
        }
    }

    /// The transition a controlword asks for (CiA 402 figure "state machine").
    pub fn next(self, cw: u16, last_cw: u16) -> State {
        use State::*;
        let fault_reset = cw & 0x80 != 0 && last_cw & 0x80 == 0;
        let (disable_voltage, quick_stop) = (cw & 0x02 == 0, cw & 0x06 == 0x02);
        let shutdown = cw & 0x87 == 0x06;
        let switch_on = cw & 0x8f == 0x07;
        let enable = cw & 0x8f == 0x0f;
        match self {
            Fault if fault_reset => SwitchOnDisabled,
            Fault => Fault,
            _ if disable_voltage => SwitchOnDisabled,
            OperationEnabled | QuickStopActive if quick_stop => QuickStopActive,
            _ if quick_stop => SwitchOnDisabled,
            SwitchOnDisabled if shutdown => ReadyToSwitchOn,
            SwitchedOn | OperationEnabled if shutdown => ReadyToSwitchOn,
            ReadyToSwitchOn if switch_on => SwitchedOn,
            OperationEnabled if switch_on => SwitchedOn,
            ReadyToSwitchOn | SwitchedOn | QuickStopActive if enable => OperationEnabled,
            s => s,
        }
    }
}

/// Encoder resolution of the emulated drive, counts per metre (1 nm).
pub const COUNTS_PER_M: f64 = 1e9;

/// The stage behind the power stage, whichever model.
trait Axis {
    fn apply(&mut self, force: f64);
    fn hold(&mut self);
    fn measured_m(&mut self) -> f64;
}

impl<P: Plant> Axis for Stage<P> {
    fn apply(&mut self, force: f64) {
        Stage::apply(self, force);
    }
    fn hold(&mut self) {
        Stage::hold(self);
    }
    fn measured_m(&mut self) -> f64 {
        self.measure().measured_m
    }
}

/// The stage the drive moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Model {
    /// The seed-000 wafer stage at its model's rate, with the emulator's wafer config
    /// (deploy/config/wafer.plant.toml): f_d = −20 N, 1 nm noise.
    Seed000,
    /// The seed-002 linear motor at this rate, Hz, with the emulator's linear config
    /// (deploy/config/linear.plant.toml): a 0.1 step from 0.2 s, 0.1 µm noise.
    Seed002(f64),
}

impl Model {
    /// Motor force (the plant's input unit) per N·m of torque: what a config's
    /// `drive.force_per_nm` says for this drive. Per model, so that the torque's per mille
    /// resolves the model's commands (up to 2000 N on seed 000, about 0.1-10 on seed 002).
    pub fn force_per_nm(self) -> f64 {
        match self {
            Model::Seed000 => 100.0,
            Model::Seed002(_) => 2.0,
        }
    }
}

/// The drive and its stage.
pub struct Drive {
    /// The CiA 402 state.
    pub state: State,
    stage: Box<dyn Axis>,
    force_per_nm: f64,
    period_s: f64,
    last_cw: u16,
    last_m: f64,
    /// An injected fault: its code, taken at the next cycle.
    pub pending_fault: Option<u16>,
}

impl Drive {
    /// The stage of `model`, braked until Operation Enabled.
    pub fn new(model: Model) -> Self {
        let (stage, period_s): (Box<dyn Axis>, f64) = match model {
            Model::Seed000 => {
                let m = control::models::seed000();
                let plant = m
                    .delayed_plant()
                    .expect("the shipped seed-000 model is valid");
                let config = stage_config(-20.0, 0.0, 1e-9, 5000);
                (
                    Box::new(Stage::new(plant, m.period_s(), config)),
                    m.period_s(),
                )
            }
            Model::Seed002(rate_hz) => {
                let period_s = 1.0 / rate_hz;
                let plant = control::models::seed002()
                    .delayed_plant(period_s)
                    .expect("the shipped seed-002 model is valid");
                let config = stage_config(0.1, 0.2, 1e-7, 2);
                (Box::new(Stage::new(plant, period_s, config)), period_s)
            }
        };
        Self {
            state: State::SwitchOnDisabled,
            stage,
            force_per_nm: model.force_per_nm(),
            period_s,
            last_cw: 0,
            last_m: 0.0,
            pending_fault: None,
        }
    }

    /// The power stage off: the brake holds the stage, Switch On Disabled (a fault stays).
    pub fn power_off(&mut self) {
        if self.state != State::Fault {
            self.state = State::SwitchOnDisabled;
        }
    }

    /// The stage's period, s.
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// One bus cycle: the outputs just received (in `od`) drive the state machine and the
    /// stage for one period; the inputs of the next frame are written back to `od`.
    pub fn cycle(&mut self, od: &mut Dictionary) {
        let cw = od.get(0x6040) as u16;
        let shown = self.state;
        self.state = match self.pending_fault.take() {
            Some(code) => {
                od.set(0x603f, u32::from(code));
                State::Fault
            }
            None => self.state.next(cw, self.last_cw),
        };
        if self.state == State::SwitchOnDisabled && od.get(0x603f) != 0 {
            od.set(0x603f, 0);
        }
        self.last_cw = cw;
        let mode = od.get(0x6060) as u8;
        od.set(0x6061, u32::from(mode));
        let permille = f64::from(od.get(0x6071) as u16 as i16);
        let torque_nm = permille * 1e-3 * f64::from(RATED_TORQUE_MNM) * 1e-3;
        let mut applied = 0.0;
        if self.state == State::OperationEnabled && mode == MODE_CST {
            applied = permille;
            self.stage.apply(torque_nm * self.force_per_nm);
        } else {
            // Not enabled (or quick stop, fault): the brake holds the stage.
            self.stage.hold();
            if self.state == State::QuickStopActive && shown == State::QuickStopActive {
                // Standing (and shown for a cycle): quick stop option 2, to Switch On Disabled.
                self.state = State::SwitchOnDisabled;
            }
        }
        let y = self.stage.measured_m();
        let v = (y - self.last_m) / self.period_s;
        self.last_m = y;
        od.set(0x6041, u32::from(self.state.statusword()));
        od.set(0x6064, (y * COUNTS_PER_M).round() as i32 as u32);
        od.set(0x606c, (v * COUNTS_PER_M).round() as i32 as u32);
        od.set(0x6077, applied as i16 as u16 as u32);
    }
}

/// A force disturbance stepping to `force` at `at_s`, and the noise.
fn stage_config(force: f64, at_s: f64, noise_std_m: f64, noise_seed: u64) -> StageConfig {
    StageConfig {
        disturbance: Disturbance {
            force_n: Step { at_s, value: force },
            output_m: Step::default(),
        },
        noise_std_m,
        noise_seed,
        extra_delay: 0,
        t0_s: 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ethercat_drive_walks_the_cia402_states_and_faults_and_resets() {
        use State::*;
        let s = SwitchOnDisabled.next(0x06, 0);
        assert_eq!(s, ReadyToSwitchOn);
        let s = s.next(0x07, 0x06);
        assert_eq!(s, SwitchedOn);
        let s = s.next(0x0f, 0x07);
        assert_eq!(s, OperationEnabled);
        assert_eq!(s.next(0x02, 0x0f), QuickStopActive);
        assert_eq!(s.next(0x00, 0x0f), SwitchOnDisabled);
        assert_eq!(Fault.next(0x0f, 0x0f), Fault);
        assert_eq!(Fault.next(0x80, 0x00), SwitchOnDisabled);
    }
}
