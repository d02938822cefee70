//! Reading a recording from start to end, record by record, with the byte offset of each.
//! `info`, `replay`, `recover` and the tuner's `offline` all read through [`open`] and
//! [`Recording::scan`], and each decides what to do with what the scan found:
//!
//! - a file cut off by a crash yields everything up to its last complete record, and
//!   [`End::CutOff`] says where it ends;
//! - a damaged part in the middle (a chunk whose data or header was overwritten) is skipped,
//!   reported as a [`Damage`], and the scan goes on at the next record: where the summary's
//!   index says the next chunk starts, or, without an index, at the next place a record can be
//!   read whole (a chunk must decompress and match its CRC);
//! - a file that is not a recording at all (no magic, or no header after it) is [`NotMcap`].

use std::collections::HashMap;
use std::sync::Arc;

use mcap::read::parse_record;
use mcap::records::{MessageHeader, Metadata, Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde::Serialize;

use crate::codec::Stream;

/// The 8 bytes an MCAP file starts and ends with.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Opcode and length that start every record.
const RECORD_HEAD: usize = 9;

/// A footer record: its head and summary start, summary offset start and CRC.
const FOOTER_BYTES: usize = RECORD_HEAD + 20;

/// A data-end record: its head and the data section's CRC.
pub const DATA_END_BYTES: usize = RECORD_HEAD + 4;

/// Largest uncompressed chunk accepted (this recorder writes 1 MiB chunks; other writers'
/// are rarely above a few MiB).
const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// Largest header record taken for the start of a cut-off recording (a header holds two
/// short strings; a larger claim right after the magic is garbage, not a recording).
const MAX_HEADER_BYTES: u64 = 64 << 10;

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

impl ChannelInfo {
    fn new(
        id: u16,
        topic: String,
        message_encoding: String,
        metadata: std::collections::BTreeMap<String, String>,
        schema: Option<(String, String, Vec<u8>)>,
    ) -> Self {
        let stream = schema
            .as_ref()
            .and_then(|(name, _, _)| Stream::from_schema_name(name));
        Self {
            id,
            topic,
            message_encoding,
            metadata,
            schema,
            stream,
        }
    }
}

/// What [`Recording::scan`] hands its callback, in file order.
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
        /// The summary section is there and readable (channels, statistics, chunk index).
        summary: bool,
    },
    /// The records stop before the footer and nothing readable follows: a crash or a copy
    /// cut the file off. Everything before `at` was read.
    CutOff {
        /// Byte offset of the first record that is not there whole.
        at: u64,
        /// Why it could not be read.
        reason: String,
    },
}

/// A part in the middle of a file that could not be read and was skipped: the scan went on
/// after it, so a caller that uses what it read is using a recording with a hole.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Damage {
    /// The chunks lost, numbered from 1 in file order: by the summary's index when the file
    /// has one, else as the scan found them (a damaged chunk header that no longer reads as a
    /// chunk is not counted, and then this is empty).
    pub chunks: Vec<u64>,
    /// Chunks in the file by its index (`None`: no index).
    pub chunks_in_file: Option<u64>,
    /// Byte offset where the unreadable part starts.
    pub offset: u64,
    /// Bytes skipped to the next readable record.
    pub skipped_bytes: u64,
    /// Why it could not be read.
    pub reason: String,
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let bytes = format!(
            "bytes {}..{}",
            self.offset,
            self.offset + self.skipped_bytes
        );
        let of = self
            .chunks_in_file
            .map_or(String::new(), |n| format!(" of {n}"));
        match self.chunks.as_slice() {
            [] => write!(f, "{bytes} are damaged ({})", self.reason),
            [c] => write!(f, "chunk {c}{of} ({bytes}) is damaged ({})", self.reason),
            cs => {
                let list: Vec<String> = cs.iter().map(u64::to_string).collect();
                write!(
                    f,
                    "chunks {}{of} ({bytes}) are damaged ({})",
                    list.join(", "),
                    self.reason
                )
            }
        }
    }
}

/// The damage a scan found, as the error of a caller that does not go on past it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damaged(pub Vec<Damage>);

impl std::fmt::Display for Damaged {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.0.as_slice() {
            [] => f.write_str("no damage"),
            [d] => write!(f, "{d}"),
            [d, rest @ ..] => write!(f, "{d}, and {} more damaged parts", rest.len()),
        }
    }
}

/// What a scan found besides the items.
#[derive(Debug, Clone)]
pub struct ScanReport {
    /// How the file ended.
    pub end: End,
    /// Damaged parts skipped, in file order.
    pub damage: Vec<Damage>,
    /// Complete chunks read.
    pub chunks: u64,
    /// File size, bytes.
    pub file_bytes: u64,
}

impl ScanReport {
    /// `Err` if a part was skipped: for a caller that must not use a recording with a hole
    /// unless asked to.
    pub fn intact(&self) -> Result<(), Damaged> {
        if self.damage.is_empty() {
            Ok(())
        } else {
            Err(Damaged(self.damage.clone()))
        }
    }
}

/// A file that is not a recording at all.
#[derive(Debug)]
pub struct NotMcap(pub String);

impl std::fmt::Display for NotMcap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// What the summary section tells about the data section.
struct Index {
    /// Offsets where records start, by the summary: chunks, metadata, attachments and the
    /// data end; sorted.
    starts: Vec<u64>,
    /// Offsets of the chunks; sorted.
    chunks: Vec<u64>,
    /// The channels, for messages whose Channel record was in a damaged chunk.
    channels: HashMap<u16, Arc<ChannelInfo>>,
}

/// A recording, checked to be an MCAP file that starts with a header, and its index.
pub struct Recording<'a> {
    buf: &'a [u8],
    index: Option<Index>,
}

/// One record read at an offset.
enum Step<'a> {
    /// A record outside chunks, and where the next one starts.
    Record(Record<'a>, usize),
    /// A chunk read whole: its records, and where the next record starts.
    Chunk(Vec<Record<'static>>, usize),
    /// The file ends inside this record.
    CutOff(String),
    /// The record is there but cannot be read; where it would end, if its length is
    /// within the file.
    Bad(String, Option<usize>),
}

/// Where a scan goes after a record.
enum Next {
    /// On to the record at this offset.
    At(usize),
    /// Nowhere: the file ends so.
    End(End),
}

impl Next {
    /// On to `next`, unless the callback asked to stop (then the scan counts as complete).
    fn unless_stopped(go_on: bool, next: usize) -> Next {
        if go_on {
            Next::At(next)
        } else {
            Next::End(End::Complete { summary: false })
        }
    }
}

/// Checks that `buf` (a whole file) is an MCAP recording and reads its index.
pub fn open(buf: &[u8]) -> Result<Recording<'_>, NotMcap> {
    if buf.len() < MAGIC.len() || &buf[..MAGIC.len()] != MAGIC {
        return Err(NotMcap(
            "not an MCAP file (it does not start with the MCAP magic bytes)".into(),
        ));
    }
    let at = MAGIC.len();
    let not = |why: String| NotMcap(format!("not an MCAP recording: {why} at byte {at}"));
    // A file cut off right after its magic is an empty recording, not garbage.
    if let Some(&opcode) = buf.get(at) {
        if opcode != op::HEADER {
            return Err(not(format!(
                "the first record is not a header (opcode {opcode:#04x})"
            )));
        }
        match read_at(buf, at) {
            Step::Record(Record::Header(_), _) => {}
            Step::CutOff(_) if claimed_len(buf, at).is_none_or(|l| l <= MAX_HEADER_BYTES) => {}
            Step::CutOff(_) => {
                return Err(not(format!(
                    "the header claims {} bytes",
                    claimed_len(buf, at).unwrap_or(0)
                )));
            }
            Step::Bad(why, _) => return Err(not(format!("unreadable header ({why})"))),
            Step::Record(..) | Step::Chunk(..) => {
                return Err(not("the first record is not a header".into()));
            }
        }
    }
    Ok(Recording {
        buf,
        index: read_index(buf),
    })
}

/// [`open`] and [`Recording::scan`] in one.
pub fn scan(buf: &[u8], on: impl FnMut(Item<'_>) -> bool) -> Result<ScanReport, NotMcap> {
    Ok(open(buf)?.scan(on))
}

impl Recording<'_> {
    /// Reads the data section from start to end, calling `on` for every channel, message and
    /// metadata record; skips damaged parts (reported) and stops at the data end, at the
    /// footer or where the file is cut off. `on` returns `false` to stop early (reported as
    /// complete).
    pub fn scan(&self, mut on: impl FnMut(Item<'_>) -> bool) -> ScanReport {
        let buf = self.buf;
        let mut schemas: HashMap<u16, (String, String, Vec<u8>)> = HashMap::new();
        let mut channels: HashMap<u16, Arc<ChannelInfo>> = HashMap::new();
        let mut report = ScanReport {
            end: End::CutOff {
                at: MAGIC.len() as u64,
                reason: String::new(),
            },
            damage: Vec::new(),
            chunks: 0,
            file_bytes: buf.len() as u64,
        };
        // Chunk records found, good or bad: their numbers where there is no index.
        let mut chunks_seen = 0u64;
        let index = self.index.as_ref();
        let mut at = MAGIC.len();
        loop {
            if at == buf.len() {
                report.end = End::CutOff {
                    at: at as u64,
                    reason: "the file ends without a footer".into(),
                };
                return report;
            }
            let next = match self.read_at(at) {
                Step::Record(Record::Footer(_), _) => Next::End(self.complete()),
                Step::Record(Record::DataEnd(_), next) => Next::End(self.end_after_data(next)),
                Step::Record(r, next) => Next::unless_stopped(
                    handle(r, &mut schemas, &mut channels, index, &mut on),
                    next,
                ),
                Step::Chunk(records, next) => {
                    chunks_seen += 1;
                    report.chunks += 1;
                    let go_on = hand_on_chunk(records, &mut schemas, &mut channels, index, &mut on);
                    Next::unless_stopped(go_on, next)
                }
                Step::CutOff(reason) => {
                    self.past_cut_off(at, reason, &mut chunks_seen, &mut report.damage)
                }
                Step::Bad(reason, end) => {
                    self.past_bad(at, end, reason, &mut chunks_seen, &mut report.damage)
                }
            };
            match next {
                Next::At(next) => at = next,
                Next::End(end) => {
                    report.end = end;
                    return report;
                }
            }
        }
    }

    /// How a file ends that was read to its footer.
    fn complete(&self) -> End {
        End::Complete {
            summary: self.index.is_some(),
        }
    }

    /// How a file ends whose data section ends at `next`: the summary after it is only an
    /// index, so it is complete if the footer is there.
    fn end_after_data(&self, next: usize) -> End {
        if footer(self.buf).is_some() {
            self.complete()
        } else {
            End::CutOff {
                at: next as u64,
                reason: "the summary or footer after the data is cut off".into(),
            }
        }
    }

    /// Past a record at `at` that runs beyond the end of the file.
    fn past_cut_off(
        &self,
        at: usize,
        reason: String,
        chunks_seen: &mut u64,
        damage: &mut Vec<Damage>,
    ) -> Next {
        match self.resume(at, None) {
            // A length that runs past the end, yet a readable record follows: the length
            // itself was damaged.
            Some(next) => {
                damage.push(self.damage(at, next, chunks_seen, reason));
                Next::At(next)
            }
            None => Next::End(End::CutOff {
                at: at as u64,
                reason,
            }),
        }
    }

    /// Past an unreadable record at `at` (that says it ends at `end`): it is damage.
    fn past_bad(
        &self,
        at: usize,
        end: Option<usize>,
        reason: String,
        chunks_seen: &mut u64,
        damage: &mut Vec<Damage>,
    ) -> Next {
        let buf = self.buf;
        let next = self.resume(at, end);
        damage.push(self.damage(at, next.unwrap_or(buf.len()), chunks_seen, reason));
        match next {
            Some(next) => Next::At(next),
            None => Next::End(End::CutOff {
                at: buf.len() as u64,
                reason: "nothing readable follows the damage, and no footer".into(),
            }),
        }
    }

    /// [`read_at`], held to the index: where it says a chunk starts, anything else is damage.
    fn read_at(&self, at: usize) -> Step<'_> {
        let step = read_at(self.buf, at);
        let indexed_chunk = self
            .index
            .as_ref()
            .is_some_and(|ix| ix.chunks.binary_search(&(at as u64)).is_ok());
        match step {
            Step::Record(_, end) if indexed_chunk => Step::Bad(
                format!(
                    "the index has a chunk here, the file a record of opcode {:#04x}",
                    self.buf[at]
                ),
                Some(end),
            ),
            step => step,
        }
    }

    /// Where reading goes on after an unreadable record at `at`: `end` (where the record
    /// says it ends) if a record can be read there before the next start the index knows,
    /// else that start, else the next offset where a record can be read.
    fn resume(&self, at: usize, end: Option<usize>) -> Option<usize> {
        let buf = self.buf;
        let indexed = self
            .index
            .as_ref()
            .and_then(|ix| ix.starts.iter().map(|&s| s as usize).find(|&s| s > at));
        let readable = |p: usize| matches!(read_at(buf, p), Step::Record(..) | Step::Chunk(..));
        // The record's own end where it reads and is no further than the index allows: the
        // records after a damaged chunk (its message indexes) are not damaged.
        end.filter(|&e| e > at && e < buf.len() && indexed.is_none_or(|i| e <= i) && readable(e))
            .or(indexed)
            .or_else(|| (at + 1..buf.len()).find(|&p| plausible(buf, p) && readable(p)))
    }

    /// The damage of the bytes `at..next`.
    fn damage(&self, at: usize, next: usize, chunks_seen: &mut u64, reason: String) -> Damage {
        let (chunks, chunks_in_file) = match &self.index {
            Some(ix) => (
                (1..)
                    .zip(&ix.chunks)
                    .filter(|&(_, &s)| s >= at as u64 && s < next as u64)
                    .map(|(n, _)| n)
                    .collect(),
                Some(ix.chunks.len() as u64),
            ),
            None if self.buf[at] == op::CHUNK => {
                *chunks_seen += 1;
                (vec![*chunks_seen], None)
            }
            None => (Vec::new(), None),
        };
        Damage {
            chunks,
            chunks_in_file,
            offset: at as u64,
            skipped_bytes: (next - at) as u64,
            reason,
        }
    }
}

/// The length the record at `at` claims, if its head is there.
fn claimed_len(buf: &[u8], at: usize) -> Option<u64> {
    let head = buf.get(at + 1..at + RECORD_HEAD)?;
    Some(u64::from_le_bytes(head.try_into().ok()?))
}

/// Whether a record to go on at could start at `p`: one that lives only outside chunks (so
/// the records inside an uncompressed chunk are never taken for the next one), with a length
/// within the file.
fn plausible(buf: &[u8], p: usize) -> bool {
    [op::CHUNK, op::METADATA, op::DATA_END, op::FOOTER].contains(&buf[p])
        && claimed_len(buf, p).is_some_and(|l| l <= (buf.len() - p - RECORD_HEAD) as u64)
}

/// The footer at the end of the file, with its offset, if the file ends with one and the
/// closing magic.
fn footer(buf: &[u8]) -> Option<(usize, mcap::records::Footer)> {
    let at = buf.len().checked_sub(FOOTER_BYTES + MAGIC.len())?;
    if &buf[buf.len() - MAGIC.len()..] != MAGIC
        || buf[at] != op::FOOTER
        || claimed_len(buf, at) != Some(20)
    {
        return None;
    }
    match parse_record(op::FOOTER, &buf[at + RECORD_HEAD..at + FOOTER_BYTES]) {
        Ok(Record::Footer(f)) => Some((at, f)),
        _ => None,
    }
}

/// The summary's index, when the file ends with a footer and has a readable summary.
fn read_index(buf: &[u8]) -> Option<Index> {
    let (footer_at, f) = footer(buf)?;
    let summary = mcap::read::Summary::read(buf).ok().flatten()?;
    let mut chunks: Vec<u64> = summary
        .chunk_indexes
        .iter()
        .map(|c| c.chunk_start_offset)
        .collect();
    chunks.sort_unstable();
    let data_end = if f.summary_start > 0 {
        usize::try_from(f.summary_start).ok()?
    } else {
        footer_at
    }
    .checked_sub(DATA_END_BYTES)
    .filter(|&p| buf.get(p) == Some(&op::DATA_END));
    let mut starts: Vec<u64> = chunks
        .iter()
        .copied()
        .chain(summary.metadata_indexes.iter().map(|m| m.offset))
        .chain(summary.attachment_indexes.iter().map(|a| a.offset))
        .chain(data_end.map(|p| p as u64))
        .collect();
    starts.sort_unstable();
    let channels = summary
        .channels
        .values()
        .map(|c| {
            let schema = c
                .schema
                .as_ref()
                .map(|s| (s.name.clone(), s.encoding.clone(), s.data.to_vec()));
            let info = ChannelInfo::new(
                c.id,
                c.topic.clone(),
                c.message_encoding.clone(),
                c.metadata.clone(),
                schema,
            );
            (c.id, Arc::new(info))
        })
        .collect();
    Some(Index {
        starts,
        chunks,
        channels,
    })
}

/// Reads the record at `at`; a chunk is decompressed and its CRC checked before any of it
/// is handed out, so a damaged chunk is lost whole and never half.
fn read_at(buf: &[u8], at: usize) -> Step<'_> {
    let Some(len) = claimed_len(buf, at) else {
        return Step::CutOff("the last record's header is cut off".into());
    };
    let opcode = buf[at];
    let start = at + RECORD_HEAD;
    let Some(end) = usize::try_from(len)
        .ok()
        .and_then(|l| start.checked_add(l))
        .filter(|&e| e <= buf.len())
    else {
        return Step::CutOff(format!(
            "a record of {len} bytes is cut off after {} bytes",
            buf.len() - start
        ));
    };
    match opcode {
        // Not used here, and the `mcap` crate's parser can panic on a damaged one: skipped.
        op::ATTACHMENT => {
            let data = std::borrow::Cow::Borrowed(&buf[start..end]);
            return Step::Record(Record::Unknown { opcode, data }, end);
        }
        // Reserved opcodes (private ones are 0x80 and above): a damaged record.
        0x00 | 0x10..=0x7f => {
            return Step::Bad(format!("unknown record opcode {opcode:#04x}"), Some(end));
        }
        _ => {}
    }
    let record = match parse_record(opcode, &buf[start..end]) {
        Ok(r) => r,
        Err(e) => {
            return Step::Bad(
                format!("unreadable record (opcode {opcode:#04x}): {e}"),
                Some(end),
            );
        }
    };
    match record {
        Record::Footer(_) => match footer(buf) {
            Some((f, _)) if f == at => Step::Record(record, buf.len()),
            // Cut off inside the closing magic.
            _ if buf.len() - end < MAGIC.len() && MAGIC.starts_with(&buf[end..]) => {
                Step::CutOff("the closing magic is cut off".into())
            }
            _ => Step::Bad("a footer that does not end the file".into(), Some(end)),
        },
        Record::Chunk { header, data } => {
            // The reader allocates what a chunk header claims: check the claim first, so a
            // damaged header is an error and not an out-of-memory abort.
            if header.compressed_size != data.len() as u64
                || header.uncompressed_size > MAX_CHUNK_BYTES
            {
                return Step::Bad(
                    format!(
                        "damaged chunk header ({} bytes compressed, {} claimed, {} uncompressed claimed)",
                        data.len(),
                        header.compressed_size,
                        header.uncompressed_size
                    ),
                    Some(end),
                );
            }
            match chunk_records(&buf[at..end]) {
                Ok(records) => Step::Chunk(records, end),
                Err(e) => Step::Bad(format!("damaged chunk: {e}"), Some(end)),
            }
        }
        r => Step::Record(r, end),
    }
}

/// The records inside one chunk record (opcode, length and body), decompressed with its CRC
/// checked first. Every record inside is held to [`MAX_CHUNK_BYTES`]: the reader allocates what a
/// record claims, and a damaged chunk must be an error, not an out-of-memory abort.
fn chunk_records(record: &[u8]) -> Result<Vec<Record<'static>>, mcap::McapError> {
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_record_length_limit(MAX_CHUNK_BYTES as usize)
            .with_validate_chunk_crcs(true)
            // The CRC is checked before any record inside is parsed: the `mcap` crate's
            // parser can panic on a damaged record (an attachment's lengths).
            .with_prevalidate_chunk_crcs(true),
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

/// Hands on the records of a chunk read whole, then its end, until `on` asks to stop;
/// `false` if it did.
fn hand_on_chunk(
    records: Vec<Record<'static>>,
    schemas: &mut HashMap<u16, (String, String, Vec<u8>)>,
    channels: &mut HashMap<u16, Arc<ChannelInfo>>,
    index: Option<&Index>,
    on: &mut impl FnMut(Item<'_>) -> bool,
) -> bool {
    records
        .into_iter()
        .all(|r| handle(r, schemas, channels, index, on))
        && on(Item::ChunkEnd)
}

fn handle(
    r: Record<'_>,
    schemas: &mut HashMap<u16, (String, String, Vec<u8>)>,
    channels: &mut HashMap<u16, Arc<ChannelInfo>>,
    index: Option<&Index>,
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
            let info = Arc::new(ChannelInfo::new(
                c.id,
                c.topic,
                c.message_encoding,
                c.metadata,
                schema,
            ));
            channels.insert(c.id, Arc::clone(&info));
            on(Item::Channel(info))
        }
        Record::Message { header, data } => {
            // A channel defined in a damaged chunk is still in the summary.
            if !channels.contains_key(&header.channel_id) {
                if let Some(c) = index.and_then(|ix| ix.channels.get(&header.channel_id)) {
                    channels.insert(c.id, Arc::clone(c));
                    if !on(Item::Channel(Arc::clone(c))) {
                        return false;
                    }
                }
            }
            match channels.get(&header.channel_id) {
                Some(ch) => on(Item::Message {
                    channel: ch,
                    header,
                    data: &data,
                }),
                // A message of an unknown channel cannot be interpreted; skip it.
                None => true,
            }
        }
        Record::Metadata(m) => on(Item::Metadata(&m)),
        _ => true,
    }
}

/// Reads a whole file, with the path in the error.
pub fn load(path: &std::path::Path) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::io::Cursor;

    use super::*;

    /// A recording of `messages` small messages in 4 KiB chunks (about 70 messages each),
    /// closed with its summary, as this recorder writes it.
    fn recording(messages: u32) -> Vec<u8> {
        let mut w = crate::writer::write_options()
            .chunk_size(Some(4096))
            .create(Cursor::new(Vec::new()))
            .unwrap();
        let schema = w.add_schema("servo.Test", "jsonschema", b"{}").unwrap();
        let ch = w
            .add_channel(schema, "/t", "json", &BTreeMap::new())
            .unwrap();
        w.write_metadata(&Metadata {
            name: "test".into(),
            metadata: BTreeMap::from([("k".into(), "v".into())]),
        })
        .unwrap();
        for i in 0..messages {
            let header = MessageHeader {
                channel_id: ch,
                sequence: i,
                log_time: u64::from(i) * 200_000,
                publish_time: u64::from(i) * 200_000,
            };
            let data = format!("{{\"i\":{i},\"x\":{}}}", (i * 7919) % 10007);
            w.write_to_known_channel(&header, data.as_bytes()).unwrap();
        }
        w.finish().unwrap();
        w.into_inner().into_inner()
    }

    /// What a scan of `buf` read: messages per complete chunk (in order), and the report.
    fn read(buf: &[u8]) -> (Vec<u64>, ScanReport) {
        let mut per_chunk = vec![0u64];
        let report = scan(buf, |item| {
            match item {
                Item::Message { .. } => *per_chunk.last_mut().unwrap() += 1,
                Item::ChunkEnd => per_chunk.push(0),
                _ => {}
            }
            true
        })
        .unwrap();
        per_chunk.pop();
        (per_chunk, report)
    }

    /// The (offset, length) of every chunk record, walking the records from the magic on
    /// (independently of the reader under test).
    fn chunk_records(buf: &[u8]) -> Vec<(usize, usize)> {
        let mut at = MAGIC.len();
        let mut out = Vec::new();
        while at + RECORD_HEAD <= buf.len() && buf[at] != op::FOOTER {
            let len = u64::from_le_bytes(buf[at + 1..at + 9].try_into().unwrap()) as usize;
            if buf[at] == op::CHUNK {
                out.push((at, RECORD_HEAD + len));
            }
            at += RECORD_HEAD + len;
        }
        out
    }

    /// Overwrites `n` bytes in the middle of chunk `k` (from 1).
    fn damage(buf: &mut [u8], k: usize, n: usize) -> usize {
        let (at, len) = chunk_records(buf)[k - 1];
        let from = at + len / 2 - n / 2;
        for (i, b) in buf[from..from + n].iter_mut().enumerate() {
            *b = 0xa5 ^ (i as u8);
        }
        at
    }

    #[test]
    fn a_damaged_chunk_in_the_middle_is_skipped_by_the_index_and_every_other_chunk_is_read() {
        let mut buf = recording(800);
        let (good, report) = read(&buf);
        assert!(good.len() >= 11, "{} chunks", good.len());
        assert!(report.damage.is_empty());
        let at = damage(&mut buf, 7, 100);
        let (got, report) = read(&buf);
        let mut want = good.clone();
        want.remove(6);
        assert_eq!(got, want);
        assert_eq!(report.end, End::Complete { summary: true });
        assert_eq!(report.damage.len(), 1, "{:?}", report.damage);
        let d = &report.damage[0];
        assert_eq!(d.chunks, vec![7]);
        assert_eq!(d.chunks_in_file, Some(good.len() as u64));
        assert_eq!(d.offset, at as u64);
        assert!(report.intact().is_err());
        let shown = Damaged(report.damage.clone()).to_string();
        assert!(
            shown.starts_with(&format!("chunk 7 of {} (bytes {at}..", good.len())),
            "{shown}"
        );
    }

    #[test]
    fn without_an_index_the_scan_finds_the_chunk_after_the_damaged_one() {
        let mut buf = recording(800);
        let (good, _) = read(&buf);
        // A recorder killed mid-run: no summary, and the last chunk cut in half.
        let (last, len) = *chunk_records(&buf).last().unwrap();
        buf.truncate(last + len / 2);
        damage(&mut buf, 7, 100);
        let (got, report) = read(&buf);
        let mut want = good[..good.len() - 1].to_vec();
        want.remove(6);
        assert_eq!(got, want);
        assert!(matches!(report.end, End::CutOff { at, .. } if at == last as u64));
        assert_eq!(report.damage.len(), 1, "{:?}", report.damage);
        assert_eq!(report.damage[0].chunks, vec![7]);
        assert_eq!(report.damage[0].chunks_in_file, None);
    }

    #[test]
    fn a_damaged_chunk_header_and_length_are_skipped_too() {
        let buf = recording(800);
        let (good, _) = read(&buf);
        let (at, _) = chunk_records(&buf)[6];
        let mut want = good.clone();
        want.remove(6);
        // The opcode, then the length (a claim past the end of the file).
        for (from, bytes) in [(at, vec![0x77u8]), (at + 1, vec![0xff; 8])] {
            let mut b = buf.clone();
            b[from..from + bytes.len()].copy_from_slice(&bytes);
            let (got, report) = read(&b);
            assert_eq!(got, want, "damage at {from}");
            assert_eq!(report.damage.len(), 1, "{:?}", report.damage);
            assert_eq!(report.damage[0].chunks, vec![7]);
            assert_eq!(report.end, End::Complete { summary: true });
        }
    }

    #[test]
    fn a_cut_off_end_is_not_damage_and_everything_before_it_is_read() {
        let buf = recording(800);
        let (good, _) = read(&buf);
        let (last, len) = *chunk_records(&buf).last().unwrap();
        for cut in [last + 3, last + len / 2, last + len - 1] {
            let (got, report) = read(&buf[..cut]);
            assert_eq!(got, good[..good.len() - 1], "cut at {cut}");
            assert!(report.damage.is_empty(), "{:?}", report.damage);
            assert!(matches!(report.end, End::CutOff { at, .. } if at == last as u64));
        }
    }

    #[test]
    fn messages_after_a_damaged_first_chunk_keep_their_channel_from_the_summary() {
        let mut buf = recording(800);
        let (good, _) = read(&buf);
        damage(&mut buf, 1, 100);
        let (got, report) = read(&buf);
        assert_eq!(got, good[1..]);
        assert_eq!(report.damage[0].chunks, vec![1]);
    }

    #[test]
    fn garbage_after_the_magic_is_not_a_recording() {
        let mut noise = MAGIC.to_vec();
        let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
        for _ in 0..4096 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            noise.push(x as u8);
        }
        let huge = [&MAGIC[..], &[op::CHUNK], &u64::MAX.to_le_bytes()].concat();
        let huge_header = [&MAGIC[..], &[op::HEADER], &u64::MAX.to_le_bytes()].concat();
        for (what, b) in [
            ("noise", noise),
            ("huge", huge),
            ("huge header", huge_header),
        ] {
            let e = open(&b).err().unwrap_or_else(|| panic!("{what}: accepted"));
            assert!(
                e.0.starts_with("not an MCAP recording: ") && e.0.ends_with(" at byte 8"),
                "{what}: {e}"
            );
        }
        // A real recording cut off inside its header is an empty, cut-off recording.
        let buf = recording(10);
        for n in [8, 9, 17, 20] {
            let (got, report) = read(&buf[..n]);
            assert!(got.is_empty());
            assert!(report.damage.is_empty());
            assert!(
                matches!(report.end, End::CutOff { at: 8, .. }),
                "{n}: {:?}",
                report.end
            );
        }
    }
}
