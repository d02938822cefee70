//! `recorder recover IN OUT`: copies every intact chunk (and the schemas, channels and
//! metadata) of a file cut off by a crash or damaged in the middle into a new, properly
//! closed file, and says what was lost: the damaged chunks it dropped and the cut-off end.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use mcap::records::MessageHeader;
use serde::Serialize;

use crate::read::{Damage, End, Item};

/// What `recover` did.
#[derive(Debug, Clone, Default, Serialize)]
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
    /// Damaged parts dropped.
    pub dropped: Vec<Damage>,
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
    // Not a recording: an error before an output file exists.
    let recording = crate::read::open(&buf).map_err(|e| format!("{}: {e}", input.display()))?;
    let file =
        File::create(output).map_err(|e| format!("cannot create {}: {e}", output.display()))?;
    let r = copy(&recording, file, output);
    if r.is_err() {
        // A half-written output is worth nothing next to the input it came from.
        let _ = std::fs::remove_file(output);
    }
    r
}

/// Copies what `recording` holds into `file` (the new `output`).
fn copy(
    recording: &crate::read::Recording<'_>,
    file: File,
    output: &Path,
) -> Result<Recovery, String> {
    let werr = |e: mcap::McapError| crate::writer::write_error(output, &e);
    let mut w = crate::writer::write_options()
        .disable_seeking(false)
        .create(BufWriter::new(file))
        .map_err(werr)?;
    // Channel id in the input -> in the output.
    let mut ids: BTreeMap<u16, u16> = BTreeMap::new();
    let mut rec = Recovery::default();
    let mut failure: Option<String> = None;
    let report = recording.scan(|item| match copy_item(&mut w, &mut ids, &mut rec, item) {
        Ok(()) => true,
        Err(e) => {
            failure = Some(werr(e));
            false
        }
    });
    if let Some(f) = failure {
        return Err(f);
    }
    w.finish().map_err(werr)?;
    rec.chunks = report.chunks;
    rec.dropped = report.damage;
    match report.end {
        End::Complete { .. } => rec.input_complete = true,
        End::CutOff { at, reason } => {
            rec.lost_bytes = report.file_bytes.saturating_sub(at);
            rec.reason = Some(reason);
        }
    }
    Ok(rec)
}

/// Writes one item of the input to `w`, and counts it in `rec`.
fn copy_item(
    w: &mut mcap::Writer<BufWriter<File>>,
    ids: &mut BTreeMap<u16, u16>,
    rec: &mut Recovery,
    item: Item<'_>,
) -> Result<(), mcap::McapError> {
    match item {
        Item::Channel(c) => {
            let schema_id = match &c.schema {
                Some((name, enc, data)) => w.add_schema(name, enc, data)?,
                None => 0,
            };
            let id = w.add_channel(schema_id, &c.topic, &c.message_encoding, &c.metadata)?;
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
}
