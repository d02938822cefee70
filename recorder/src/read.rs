//! Reading a recording from start to end, record by record, with the byte offset of each, so
//! that a file cut off by a crash yields everything up to its last complete record and a
//! report of where it ends. `info`, `replay` and `recover` all read through [`scan`].

use std::collections::HashMap;
use std::sync::Arc;

use mcap::read::parse_record;
use mcap::records::{MessageHeader, Metadata, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::codec::Stream;

/// The 8 bytes an MCAP file starts and ends with.
const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Largest uncompressed chunk accepted (this recorder writes 1 MiB chunks; other writers'
/// are rarely above a few MiB).
const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// A channel of the file, as its Channel and Schema records describe it.
#[derive(Debug, Clone)]
pub struct ChannelInfo {
    /// The channel's id in the file.
    pub id: u16,
    /// Topic.
    pub topic: String,
    /// Message encoding (`json` for this recorder's files).
    pub message_encoding: String,
    /// Channel metadata.
    pub metadata: std::collections::BTreeMap<String, String>,
    /// The schema's name, encoding and data (`None`: no schema).
    pub schema: Option<(String, String, Vec<u8>)>,
    /// This recorder's stream, when the schema is one of ours.
    pub stream: Option<Stream>,
}

/// What [`scan`] hands its callback, in file order.
pub enum Item<'a> {
    /// A channel was defined (before its first message).
    Channel(Arc<ChannelInfo>),
    /// A message.
    Message {
        /// Its channel.
        channel: &'a Arc<ChannelInfo>,
        /// Its header (log and publish time, sequence).
        header: MessageHeader,
        /// Its payload.
        data: &'a [u8],
    },
    /// A metadata record.
    Metadata(&'a Metadata),
    /// A chunk was read whole (its messages came before this).
    ChunkEnd,
}

/// How the file ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum End {
    /// A footer and the closing magic: the file was closed properly.
    Complete {
        /// The summary section is there (channels, statistics, chunk indexes).
        summary: bool,
    },
    /// The records stop before the footer: a crash or a copy cut it off, or it was damaged.
    /// Everything before `offset` was read.
    Truncated {
        /// Byte offset of the first record that could not be read.
        offset: u64,
        /// Why it could not.
        reason: String,
    },
}

/// What a scan found besides the items.
#[derive(Debug, Clone)]
pub struct ScanReport {
    /// How the file ended.
    pub end: End,
    /// Complete chunks read.
    pub chunks: u64,
    /// File size, bytes.
    pub file_bytes: u64,
}

/// A file that is not a recording at all.
#[derive(Debug)]
pub struct NotMcap(pub String);

impl std::fmt::Display for NotMcap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Reads `buf` (a whole MCAP file) from start to end, calling `on` for every channel,
/// message and metadata record, and stops at the footer or at the first record that is cut
/// off or unreadable. `on` returns `false` to stop early (reported as complete).
pub fn scan(buf: &[u8], mut on: impl FnMut(Item<'_>) -> bool) -> Result<ScanReport, NotMcap> {
    if buf.len() < MAGIC.len() || &buf[..MAGIC.len()] != MAGIC {
        return Err(NotMcap(
            "not an MCAP file (it does not start with the MCAP magic bytes)".into(),
        ));
    }
    let mut schemas: HashMap<u16, (String, String, Vec<u8>)> = HashMap::new();
    let mut channels: HashMap<u16, Arc<ChannelInfo>> = HashMap::new();
    let mut report = ScanReport {
        end: End::Truncated {
            offset: MAGIC.len() as u64,
            reason: String::new(),
        },
        chunks: 0,
        file_bytes: buf.len() as u64,
    };
    let mut at = MAGIC.len();
    let truncated = |offset: usize, reason: String| End::Truncated {
        offset: offset as u64,
        reason,
    };
    loop {
        if at == buf.len() {
            report.end = truncated(at, "the file ends without a footer".into());
            return Ok(report);
        }
        let Some(head) = buf.get(at..at + 9) else {
            report.end = truncated(at, "the last record's header is cut off".into());
            return Ok(report);
        };
        let op = head[0];
        let len = u64::from_le_bytes(head[1..9].try_into().unwrap_or([0; 8]));
        let start = at + 9;
        let Some(body) = usize::try_from(len)
            .ok()
            .and_then(|l| start.checked_add(l))
            .and_then(|end| buf.get(start..end))
        else {
            report.end = truncated(
                at,
                format!(
                    "a record of {len} bytes is cut off after {} bytes",
                    buf.len() - start
                ),
            );
            return Ok(report);
        };
        let record = match parse_record(op, body) {
            Ok(r) => r,
            Err(e) => {
                report.end = truncated(at, format!("unreadable record (opcode {op:#04x}): {e}"));
                return Ok(report);
            }
        };
        let mut go_on = true;
        match record {
            Record::Footer(_) => {
                let tail = &buf[start + body.len()..];
                report.end = if tail == MAGIC {
                    End::Complete {
                        summary: mcap::read::Summary::read(buf).ok().flatten().is_some(),
                    }
                } else {
                    truncated(at, "the footer is not followed by the closing magic".into())
                };
                return Ok(report);
            }
            Record::Chunk { header, data } => {
                // The reader allocates what a chunk header claims: check the claim first,
                // so a damaged header is an error and not an out-of-memory abort.
                if header.compressed_size != data.len() as u64
                    || header.uncompressed_size > MAX_CHUNK_BYTES
                {
                    report.end = truncated(
                        at,
                        format!(
                            "damaged chunk header ({} bytes compressed, {} claimed, {} uncompressed claimed)",
                            data.len(),
                            header.compressed_size,
                            header.uncompressed_size
                        ),
                    );
                    return Ok(report);
                }
                // Read the whole chunk before handing out any of it: a damaged chunk is lost
                // whole, and what `on` saw is exactly the complete chunks.
                let inner = match chunk_records(&buf[at..start + body.len()]) {
                    Ok(r) => r,
                    Err(e) => {
                        report.end = truncated(at, format!("damaged chunk: {e}"));
                        return Ok(report);
                    }
                };
                for r in inner {
                    if go_on {
                        go_on = handle(r, &mut schemas, &mut channels, &mut on);
                    }
                }
                report.chunks += 1;
                if go_on {
                    go_on = on(Item::ChunkEnd);
                }
            }
            r => go_on = handle(r, &mut schemas, &mut channels, &mut on),
        }
        if !go_on {
            report.end = End::Complete { summary: false };
            return Ok(report);
        }
        at = start + body.len();
    }
}

/// The records inside one chunk record (opcode, length and body), decompressed with its CRC
/// checked. Every record inside is held to [`MAX_CHUNK_BYTES`]: the reader allocates what a
/// record claims, and a damaged chunk must be an error, not an out-of-memory abort.
fn chunk_records(record: &[u8]) -> Result<Vec<Record<'static>>, mcap::McapError> {
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_record_length_limit(MAX_CHUNK_BYTES as usize)
            .with_validate_chunk_crcs(true),
    );
    let mut input = record;
    let mut out = Vec::new();
    while let Some(event) = reader.next_event() {
        match event? {
            LinearReadEvent::ReadRequest(n) => {
                let n = n.min(input.len());
                reader.insert(n).copy_from_slice(&input[..n]);
                reader.notify_read(n);
                input = &input[n..];
            }
            LinearReadEvent::Record { data, opcode } => {
                out.push(parse_record(opcode, data)?.into_owned());
            }
        }
    }
    Ok(out)
}

fn handle(
    r: Record<'_>,
    schemas: &mut HashMap<u16, (String, String, Vec<u8>)>,
    channels: &mut HashMap<u16, Arc<ChannelInfo>>,
    on: &mut impl FnMut(Item<'_>) -> bool,
) -> bool {
    match r {
        Record::Schema { header, data } => {
            schemas
                .entry(header.id)
                .or_insert((header.name, header.encoding, data.into_owned()));
            true
        }
        Record::Channel(c) => {
            if channels.contains_key(&c.id) {
                return true;
            }
            let schema = schemas.get(&c.schema_id).cloned();
            let stream = schema
                .as_ref()
                .and_then(|(name, _, _)| Stream::from_schema_name(name));
            let info = Arc::new(ChannelInfo {
                id: c.id,
                topic: c.topic,
                message_encoding: c.message_encoding,
                metadata: c.metadata,
                schema,
                stream,
            });
            channels.insert(c.id, Arc::clone(&info));
            on(Item::Channel(info))
        }
        Record::Message { header, data } => match channels.get(&header.channel_id) {
            Some(ch) => on(Item::Message {
                channel: ch,
                header,
                data: &data,
            }),
            // A message of an unknown channel cannot be interpreted; skip it.
            None => true,
        },
        Record::Metadata(m) => on(Item::Metadata(&m)),
        _ => true,
    }
}

/// Reads a whole file, with the path in the error.
pub fn load(path: &std::path::Path) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))
}
