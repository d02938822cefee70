//! `recorder recover IN OUT`: copies every complete chunk (and the schemas, channels and
//! metadata before the cut) of a file cut off by a crash into a new, properly closed file,
//! and says what was lost.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use mcap::records::MessageHeader;
use serde::Serialize;

use crate::read::{End, Item, scan};

/// What `recover` did.
#[derive(Debug, Clone, Serialize)]
pub struct Recovery {
    /// Messages copied.
    pub messages: u64,
    /// Complete chunks read.
    pub chunks: u64,
    /// Metadata records copied.
    pub metadata: u64,
    /// Last log time copied, ns.
    pub last_log_time_ns: Option<u64>,
    /// The input was already complete (nothing was lost).
    pub input_complete: bool,
    /// Bytes of the input after the last complete record (lost).
    pub lost_bytes: u64,
    /// Why reading stopped there.
    pub reason: Option<String>,
}

/// Recovers `input` into `output`.
pub fn recover(input: &Path, output: &Path) -> Result<Recovery, String> {
    if let (Ok(a), Ok(b)) = (input.canonicalize(), output.canonicalize()) {
        if a == b {
            return Err(format!(
                "{}: the output must be another file than the input",
                output.display()
            ));
        }
    }
    let buf = crate::read::load(input)?;
    let file =
        File::create(output).map_err(|e| format!("cannot create {}: {e}", output.display()))?;
    let werr = |e: mcap::McapError| format!("cannot write {}: {e}", output.display());
    let mut w = crate::writer::write_options()
        .disable_seeking(false)
        .create(BufWriter::new(file))
        .map_err(werr)?;
    let mut ids: BTreeMap<u16, u16> = BTreeMap::new();
    let mut rec = Recovery {
        messages: 0,
        chunks: 0,
        metadata: 0,
        last_log_time_ns: None,
        input_complete: false,
        lost_bytes: 0,
        reason: None,
    };
    let mut failure: Option<String> = None;
    let report = scan(&buf, |item| {
        let r = (|| -> Result<(), mcap::McapError> {
            match item {
                Item::Channel(c) => {
                    let schema_id = match &c.schema {
                        Some((name, enc, data)) => w.add_schema(name, enc, data)?,
                        None => 0,
                    };
                    let id =
                        w.add_channel(schema_id, &c.topic, &c.message_encoding, &c.metadata)?;
                    ids.insert(c.id, id);
                }
                Item::Message {
                    channel,
                    header,
                    data,
                } => {
                    if let Some(&id) = ids.get(&channel.id) {
                        w.write_to_known_channel(
                            &MessageHeader {
                                channel_id: id,
                                ..header
                            },
                            data,
                        )?;
                        rec.messages += 1;
                        rec.last_log_time_ns = Some(
                            rec.last_log_time_ns
                                .map_or(header.log_time, |t| t.max(header.log_time)),
                        );
                    }
                }
                Item::Metadata(m) => {
                    w.write_metadata(m)?;
                    rec.metadata += 1;
                }
                Item::ChunkEnd => {}
            }
            Ok(())
        })();
        match r {
            Ok(()) => true,
            Err(e) => {
                failure = Some(werr(e));
                false
            }
        }
    })
    .map_err(|e| format!("{}: {e}", input.display()))?;
    if let Some(f) = failure {
        return Err(f);
    }
    w.finish().map_err(werr)?;
    rec.chunks = report.chunks;
    match report.end {
        End::Complete { .. } => rec.input_complete = true,
        End::Truncated { offset, reason } => {
            rec.lost_bytes = report.file_bytes.saturating_sub(offset);
            rec.reason = Some(reason);
        }
    }
    Ok(rec)
}
