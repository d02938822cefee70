//! The trace thread: publishes the loop's trace samples from the lock-free queue, so the
//! loop never loans an iceoryx2 sample (a loan allocates in iceoryx2 0.10).

use std::sync::Arc;
use std::sync::atomic::Ordering;

use ipc_types::{AxisPorts, IpcError, services};

use crate::shared::Shared;

/// Starts the trace thread; returns once its publisher is open.
pub fn spawn(axis: &str, shared: Arc<Shared>) -> Result<std::thread::JoinHandle<()>, String> {
    let axis = axis.to_string();
    let (tx, rx) = std::sync::mpsc::channel::<Result<(), IpcError>>();
    let handle = std::thread::Builder::new()
        .name("servo-trace".into())
        .spawn(move || {
            let opened = services::node(&format!("servo-trace.{axis}"))
                .and_then(|node| Ok((AxisPorts::new(&node, &axis).trace().publisher()?, node)));
            let (publisher, _node) = match opened {
                Ok(p) => {
                    let _ = tx.send(Ok(()));
                    p
                }
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            };
            loop {
                let stopping = shared.stop.load(Ordering::Relaxed);
                while let Some(t) = shared.trace.pop() {
                    let _ = publisher.send_copy(t);
                }
                if stopping {
                    break;
                }
                std::thread::sleep(std::time::Duration::from_micros(100));
            }
        })
        .map_err(|e| format!("cannot start the trace thread: {e}"))?;
    match rx.recv() {
        Ok(Ok(())) => Ok(handle),
        Ok(Err(e)) => Err(e.to_string()),
        Err(_) => Err("the trace thread died during set-up".into()),
    }
}
