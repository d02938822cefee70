//! The drive: a CiA 402 state machine in cyclic synchronous torque around the seed-000
//! wafer stage, stepped once per bus cycle (one LRW frame is one period of the stage).

use control::stage::{DelayedInputPlant, Disturbance, Stage, StageConfig, Step};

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
/// Force per N·m of motor torque (a linear motor's force constant as the drive reports it).
pub const FORCE_PER_NM: f64 = 100.0;

/// The drive and its stage.
pub struct Drive {
    /// The CiA 402 state.
    pub state: State,
    stage: Stage<DelayedInputPlant<8>>,
    period_s: f64,
    last_cw: u16,
    last_m: f64,
    /// An injected fault: its code, taken at the next cycle.
    pub pending_fault: Option<u16>,
}

impl Drive {
    /// The seed-000 wafer stage with the wafer-exchange disturbance and noise of the
    /// emulator's config (deploy/config/wafer.plant.toml), braked until Operation Enabled.
    pub fn new() -> Self {
        let model = control::models::seed000();
        let period_s = model.period_s();
        let plant = model
            .delayed_plant()
            .expect("the shipped seed-000 model is valid");
        let config = StageConfig {
            disturbance: Disturbance {
                force_n: Step {
                    at_s: 0.0,
                    value: -20.0,
                },
                output_m: Step::default(),
            },
            noise_std_m: 1e-9,
            noise_seed: 5000,
            extra_delay: 0,
            t0_s: 0.0,
        };
        Self {
            state: State::SwitchOnDisabled,
            stage: Stage::new(plant, period_s, config),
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
            self.stage.apply(torque_nm * FORCE_PER_NM);
        } else {
            // Not enabled (or quick stop, fault): the brake holds the stage.
            self.stage.hold();
            if self.state == State::QuickStopActive && shown == State::QuickStopActive {
                // Standing (and shown for a cycle): quick stop option 2, to Switch On Disabled.
                self.state = State::SwitchOnDisabled;
            }
        }
        let y = self.stage.measure().measured_m;
        let v = (y - self.last_m) / self.period_s;
        self.last_m = y;
        od.set(0x6041, u32::from(self.state.statusword()));
        od.set(0x6064, (y * COUNTS_PER_M).round() as i32 as u32);
        od.set(0x606c, (v * COUNTS_PER_M).round() as i32 as u32);
        od.set(0x6077, applied as i16 as u16 as u32);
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
