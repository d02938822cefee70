//! ethercat-adapter: the plant side of one axis on an EtherCAT CiA 402 servo drive in cyclic
//! synchronous torque, behind the axis's iceoryx2 services as `plant_emulator::adapter`
//! defines them (that module owns the timing: one bus cycle per sync instant).

pub mod bus;
pub mod cia402;
pub mod config;
pub mod drive;
pub mod pdo;
pub mod raw_socket;
pub mod scaling;
pub mod stats;
