//! Reading recordings back without trusting them: one linear scan of an MCAP
//! file's records that stops at the first record cut short or broken (a killed
//! service, a full disk), and the two tools built on it: [`recover`], which
//! rewrites what is intact into a complete file with a summary and index, and
//! [`inspect`], the summary the `bpc-daqd inspect` subcommand and the CI check
//! compare against.
//!
//! The scan walks the top-level record framing itself (opcode, length, body) so
//! it knows exactly where the input stops being usable, and decodes each record
//! with the `mcap` crate. A chunk counts only when it is complete and every
//! record inside it decodes.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::{Metadata, Record};
use mcap::{Attachment, Channel, Message, Schema};
use prost::Message as _;

use super::RecorderError;
use super::schema::{self, RawBlockProto};

/// One item of a scan, in file order.
enum Found<'a> {
    Schema(Arc<Schema<'static>>),
    Channel(Arc<Channel<'static>>),
    Message(Message<'static>),
    Attachment(Attachment<'a>),
    Metadata(Metadata),
}

/// How a scan ended.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ScanEnd {
    /// Input size, bytes.
    pub input_bytes: u64,
    /// Offset just past the last complete, decodable top-level record.
    pub valid_bytes: u64,
    /// Whether the file ended with a footer and the closing magic.
    pub complete: bool,
    /// Why the scan stopped early, when it did.
    pub stopped_because: Option<String>,
}

const MAGIC: &[u8] = mcap::MAGIC;

fn check_magic(buf: &[u8], path: &Path) -> Result<(), RecorderError> {
    if buf.len() < MAGIC.len() || &buf[..MAGIC.len()] != MAGIC {
        return Err(RecorderError::NotMcap {
            path: path.to_path_buf(),
            why: "it does not start with the MCAP magic bytes".into(),
        });
    }
    Ok(())
}

/// Scans `buf`, calling `visit` for each record of the data section, in order.
fn scan<'a>(
    buf: &'a [u8],
    path: &Path,
    mut visit: impl FnMut(Found<'a>) -> Result<(), RecorderError>,
) -> Result<ScanEnd, RecorderError> {
    check_magic(buf, path)?;
    let mut schemas: HashMap<u16, Arc<Schema<'static>>> = HashMap::new();
    let mut channels: HashMap<u16, Arc<Channel<'static>>> = HashMap::new();
    let mut pos = MAGIC.len();
    let mut end = ScanEnd {
        input_bytes: buf.len() as u64,
        valid_bytes: pos as u64,
        complete: false,
        stopped_because: None,
    };
    let mut seen_header = false;
    loop {
        if pos == buf.len() {
            end.stopped_because = Some(format!(
                "the file ends at byte {pos} without a footer (cut short)"
            ));
            break;
        }
        if buf.len() - pos < 9 {
            end.stopped_because = Some(format!("a record header is cut short at byte {pos}"));
            break;
        }
        let op = buf[pos];
        let mut len_bytes = [0u8; 8];
        len_bytes.copy_from_slice(&buf[pos + 1..pos + 9]);
        let len = u64::from_le_bytes(len_bytes);
        let body_start = pos + 9;
        let Some(body_end) = usize::try_from(len)
            .ok()
            .and_then(|l| body_start.checked_add(l))
            .filter(|&e| e <= buf.len())
        else {
            end.stopped_because = Some(format!(
                "the record at byte {pos} (opcode 0x{op:02x}) needs {len} bytes, the file ends first"
            ));
            break;
        };
        let record = match mcap::parse_record(op, &buf[body_start..body_end]) {
            Ok(r) => r,
            Err(e) => {
                end.stopped_because = Some(format!(
                    "the record at byte {pos} (opcode 0x{op:02x}) is broken: {e}"
                ));
                break;
            }
        };
        if !seen_header && !matches!(record, Record::Header(_)) {
            end.stopped_because = Some(format!("the first record (byte {pos}) is not a header"));
            break;
        }
        seen_header = true;
        // Records of a chunk are collected first: a chunk counts whole or not at all.
        let mut found = Vec::new();
        let mut stop = None;
        let mut footer = false;
        match record {
            Record::Chunk { header, data } => match mcap::read::ChunkReader::new(header, &data) {
                Ok(reader) => {
                    let mut chunk_schemas = schemas.clone();
                    let mut chunk_channels = channels.clone();
                    for inner in reader {
                        match inner.map_err(|e| e.to_string()).and_then(|r| {
                            link(r.into_owned(), &mut chunk_schemas, &mut chunk_channels)
                        }) {
                            Ok(Some(f)) => found.push(f),
                            Ok(None) => {}
                            Err(e) => {
                                stop =
                                    Some(format!("the chunk at byte {pos} does not decode: {e}"));
                                found.clear();
                                break;
                            }
                        }
                    }
                    if stop.is_none() {
                        schemas = chunk_schemas;
                        channels = chunk_channels;
                    }
                }
                Err(e) => stop = Some(format!("the chunk at byte {pos} does not decode: {e}")),
            },
            Record::Attachment { header, data, .. } => found.push(Found::Attachment(Attachment {
                log_time: header.log_time,
                create_time: header.create_time,
                name: header.name,
                media_type: header.media_type,
                data: match data {
                    Cow::Borrowed(b) => Cow::Borrowed(b),
                    Cow::Owned(v) => Cow::Owned(v),
                },
            })),
            Record::Metadata(m) => found.push(Found::Metadata(m)),
            Record::Footer(_) => footer = true,
            other @ (Record::Schema { .. } | Record::Channel(_) | Record::Message { .. }) => {
                match link(other.into_owned(), &mut schemas, &mut channels) {
                    Ok(Some(f)) => found.push(f),
                    Ok(None) => {}
                    Err(e) => stop = Some(format!("the record at byte {pos} is inconsistent: {e}")),
                }
            }
            // Indexes, statistics, data end, header, unknown records: nothing to carry over.
            _ => {}
        }
        if let Some(why) = stop {
            end.stopped_because = Some(why);
            break;
        }
        for f in found {
            visit(f)?;
        }
        pos = body_end;
        end.valid_bytes = pos as u64;
        if footer {
            end.complete = buf.len() - pos == MAGIC.len() && &buf[pos..] == MAGIC;
            if !end.complete {
                end.stopped_because = Some(format!(
                    "the footer at byte {pos} is not followed by the closing magic"
                ));
            }
            break;
        }
    }
    Ok(end)
}

/// Resolves schema, channel and message records against what came before.
fn link(
    record: Record<'static>,
    schemas: &mut HashMap<u16, Arc<Schema<'static>>>,
    channels: &mut HashMap<u16, Arc<Channel<'static>>>,
) -> Result<Option<Found<'static>>, String> {
    match record {
        Record::Schema { header, data } => {
            if header.id == 0 {
                return Err("schema id 0 is invalid".into());
            }
            let schema = Arc::new(Schema {
                id: header.id,
                name: header.name,
                encoding: header.encoding,
                data,
            });
            if let Some(old) = schemas.get(&schema.id) {
                if old != &schema {
                    return Err(format!("schema {} is redefined differently", schema.id));
                }
                return Ok(None);
            }
            schemas.insert(schema.id, schema.clone());
            Ok(Some(Found::Schema(schema)))
        }
        Record::Channel(c) => {
            let schema = match c.schema_id {
                0 => None,
                id => Some(
                    schemas
                        .get(&id)
                        .cloned()
                        .ok_or(format!("channel {} uses unknown schema {id}", c.id))?,
                ),
            };
            let channel = Arc::new(Channel {
                id: c.id,
                topic: c.topic,
                schema,
                message_encoding: c.message_encoding,
                metadata: c.metadata,
            });
            if let Some(old) = channels.get(&channel.id) {
                if old != &channel {
                    return Err(format!("channel {} is redefined differently", channel.id));
                }
                return Ok(None);
            }
            channels.insert(channel.id, channel.clone());
            Ok(Some(Found::Channel(channel)))
        }
        Record::Message { header, data } => {
            let channel = channels
                .get(&header.channel_id)
                .cloned()
                .ok_or(format!("message on unknown channel {}", header.channel_id))?;
            Ok(Some(Found::Message(Message {
                channel,
                sequence: header.sequence,
                log_time: header.log_time,
                publish_time: header.publish_time,
                data,
            })))
        }
        _ => Ok(None),
    }
}

fn read_input(path: &Path) -> Result<Vec<u8>, RecorderError> {
    std::fs::read(path).map_err(|source| RecorderError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// What [`recover`] saved.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Recovery {
    /// The rewritten file.
    pub output: PathBuf,
    /// Messages copied.
    pub messages: u64,
    /// Attachments copied.
    pub attachments: u64,
    /// Metadata records copied.
    pub metadata: u64,
    /// Where and why the input stopped being readable.
    pub input: ScanEnd,
}

/// Rewrites the intact part of `input` (a file cut short by a killed service
/// or a full disk) into `output`, a complete MCAP with a summary and index:
/// every message of every complete chunk, the schemas and channels, the
/// attachments and metadata records. `output` must not exist.
pub fn recover(input: &Path, output: &Path) -> Result<Recovery, RecorderError> {
    let buf = read_input(input)?;
    check_magic(&buf, input)?;
    let out_err = |e: mcap::McapError| RecorderError::Mcap {
        path: output.to_path_buf(),
        source: e,
    };
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(output)
        .map_err(|source| RecorderError::Io {
            path: output.to_path_buf(),
            source,
        })?;
    let mut writer = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("")
        .compression_threads(0)
        .create(std::io::BufWriter::new(file))
        .map_err(out_err)?;
    let mut summary = Recovery {
        output: output.to_path_buf(),
        messages: 0,
        attachments: 0,
        metadata: 0,
        input: ScanEnd {
            input_bytes: 0,
            valid_bytes: 0,
            complete: false,
            stopped_because: None,
        },
    };
    let end = scan(&buf, input, |found| {
        match found {
            Found::Schema(s) => {
                writer
                    .add_schema_with_id(s.id, &s.name, &s.encoding, &s.data)
                    .map_err(out_err)?;
            }
            Found::Channel(c) => {
                let schema_id = c.schema.as_ref().map_or(0, |s| s.id);
                writer
                    .add_channel_with_id(
                        c.id,
                        schema_id,
                        &c.topic,
                        &c.message_encoding,
                        &c.metadata,
                    )
                    .map_err(out_err)?;
            }
            Found::Message(m) => {
                writer.write(&m).map_err(out_err)?;
                summary.messages += 1;
            }
            Found::Attachment(a) => {
                writer.attach(&a).map_err(out_err)?;
                summary.attachments += 1;
            }
            Found::Metadata(m) => {
                writer.write_metadata(&m).map_err(out_err)?;
                summary.metadata += 1;
            }
        }
        Ok(())
    })?;
    writer.finish().map_err(out_err)?;
    let mut inner = writer.into_inner();
    std::io::Write::flush(&mut inner).map_err(|source| RecorderError::Io {
        path: output.to_path_buf(),
        source,
    })?;
    summary.input = end;
    Ok(summary)
}

/// A gap in one source's raw stream.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct GapMark {
    /// Sequence number of the block after the gap.
    pub sequence: u64,
    /// Board index of that block's first sample.
    pub first_index: u64,
    /// Samples missing before it (`gap_before`).
    pub missing_samples: u64,
    /// Blocks missing before it (a jump in `sequence`).
    pub missing_blocks: u64,
}

/// One source's raw blocks in a file.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize)]
pub struct SourceInspection {
    /// Blocks.
    pub blocks: u64,
    /// Samples (rows of 4 channels).
    pub samples: u64,
    /// Sum of every sample value of every channel, in counts.
    pub sum_samples: i128,
    /// The first sample.
    pub first_sample: Option<Vec<i32>>,
    /// The last sample.
    pub last_sample: Option<Vec<i32>>,
    /// Blocks that follow a gap.
    pub gaps: Vec<GapMark>,
}

/// What [`inspect`] found in a file.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize)]
pub struct Inspection {
    /// Messages, all topics.
    pub messages: u64,
    /// Messages per topic.
    pub topics: BTreeMap<String, u64>,
    /// Raw blocks per source (`nf`, `ff`, `psd`, `dac`).
    pub sources: BTreeMap<String, SourceInspection>,
    /// Messages on `/bpc/decimated`.
    pub decimated_rows: u64,
    /// Messages on `/bpc/events`.
    pub events: u64,
    /// Attachment names, in file order.
    pub attachments: Vec<String>,
    /// Metadata record names, in file order.
    pub metadata: Vec<String>,
    /// Whether the file has a summary section (`mcap::Summary::read` finds one).
    pub has_summary: bool,
    /// Whether that summary indexes the chunks (random access works).
    pub has_chunk_index: bool,
    /// Whether the file ended properly; when not, where it stops being readable.
    pub complete: bool,
    /// Why reading stopped early, when it did (run `bpc-daqd recover`).
    pub stopped_because: Option<String>,
}

/// The raw blocks of a recording, in file order, as the recorder was given
/// them (for re-analysis: `bpc accept --from`). A file cut short yields the
/// blocks of its complete chunks; a raw message that does not decode, or names
/// no known source, is an error.
pub fn read_raw(path: &Path) -> Result<Vec<crate::stream::RawBlock>, RecorderError> {
    use crate::stream::{RawBlock, Source};
    let buf = read_input(path)?;
    let mut out = Vec::new();
    scan(&buf, path, |found| {
        let Found::Message(m) = found else {
            return Ok(());
        };
        if m.channel
            .schema
            .as_ref()
            .is_none_or(|s| s.name != schema::RAW_SCHEMA_NAME)
        {
            return Ok(());
        }
        let bad = |why: String| RecorderError::BadMessage {
            path: path.to_path_buf(),
            why,
        };
        let topic = m.channel.topic.clone();
        let p = RawBlockProto::decode(m.data.as_ref())
            .map_err(|e| bad(format!("a {topic} message is not a bpc.RawBlock: {e}")))?;
        let source = Source::ALL
            .into_iter()
            .find(|s| s.name() == p.source)
            .ok_or_else(|| bad(format!("a {topic} block names source `{}`", p.source)))?;
        if p.channels != schema::CHANNELS_PER_SAMPLE
            || p.samples.len() % schema::CHANNELS_PER_SAMPLE as usize != 0
        {
            return Err(bad(format!(
                "a {topic} block (sequence {}) has {} channels and {} values: want 4 channels",
                p.sequence,
                p.channels,
                p.samples.len()
            )));
        }
        out.push(RawBlock {
            source,
            sequence: p.sequence,
            first_index: p.first_index,
            first_time_ns: p.first_time_ns,
            period_ns: p.period_ns,
            index_stride: p.index_stride,
            gap_before: p.gap_before,
            flags: u16::try_from(p.flags).unwrap_or(u16::MAX),
            volts_per_count: p.volts_per_count,
            samples: p
                .samples
                .chunks_exact(4)
                .map(|c| [c[0], c[1], c[2], c[3]])
                .collect(),
        });
        Ok(())
    })?;
    Ok(out)
}

/// Summarises a recording (complete or cut short) by reading every message.
/// A file that is not MCAP at all, or whose raw messages do not decode, is an error.
pub fn inspect(path: &Path) -> Result<Inspection, RecorderError> {
    let buf = read_input(path)?;
    let mut out = Inspection::default();
    let mut last_sequence: HashMap<String, u64> = HashMap::new();
    let end = scan(&buf, path, |found| {
        match found {
            Found::Message(m) => {
                out.messages += 1;
                *out.topics.entry(m.channel.topic.clone()).or_insert(0) += 1;
                let topic = m.channel.topic.as_str();
                if topic == schema::DECIMATED_TOPIC {
                    out.decimated_rows += 1;
                } else if topic == schema::EVENTS_TOPIC {
                    out.events += 1;
                } else if m
                    .channel
                    .schema
                    .as_ref()
                    .is_some_and(|s| s.name == schema::RAW_SCHEMA_NAME)
                {
                    let block = RawBlockProto::decode(m.data.as_ref()).map_err(|e| {
                        RecorderError::BadMessage {
                            path: path.to_path_buf(),
                            why: format!(
                                "a {topic} message (log time {}) is not a bpc.RawBlock: {e}",
                                m.log_time
                            ),
                        }
                    })?;
                    let width = block.channels.max(1) as usize;
                    if block.samples.len() % width != 0 {
                        return Err(RecorderError::BadMessage {
                            path: path.to_path_buf(),
                            why: format!(
                                "a {topic} block (sequence {}) holds {} values, not a multiple of {width} channels",
                                block.sequence,
                                block.samples.len()
                            ),
                        });
                    }
                    let missing_blocks = match last_sequence
                        .insert(block.source.clone(), block.sequence)
                    {
                        Some(previous) => block.sequence.saturating_sub(previous.saturating_add(1)),
                        None => 0,
                    };
                    let entry = out.sources.entry(block.source.clone()).or_default();
                    entry.blocks += 1;
                    entry.samples += (block.samples.len() / width) as u64;
                    entry.sum_samples += block.samples.iter().map(|&v| i128::from(v)).sum::<i128>();
                    if entry.first_sample.is_none() {
                        entry.first_sample = block.samples.get(..width).map(<[i32]>::to_vec);
                    }
                    if block.samples.len() >= width {
                        entry.last_sample =
                            Some(block.samples[block.samples.len() - width..].to_vec());
                    }
                    if block.gap_before > 0 || missing_blocks > 0 {
                        entry.gaps.push(GapMark {
                            sequence: block.sequence,
                            first_index: block.first_index,
                            missing_samples: block.gap_before,
                            missing_blocks,
                        });
                    }
                }
            }
            Found::Attachment(a) => out.attachments.push(a.name),
            Found::Metadata(m) => out.metadata.push(m.name),
            Found::Schema(_) | Found::Channel(_) => {}
        }
        Ok(())
    })?;
    let summary = mcap::Summary::read(&buf).ok().flatten();
    out.has_summary = summary.is_some();
    out.has_chunk_index = summary.is_some_and(|s| !s.chunk_indexes.is_empty());
    out.complete = end.complete;
    out.stopped_because = end.stopped_because;
    Ok(out)
}
