//! Reading recordings back, complete or cut short by a crash.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use mcap::McapError;
use mcap::records::{Record as McapRecord, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::metadata::names;
use crate::records::CHANNEL_COUNT;
use crate::schema::MESSAGE_ENCODING;
use crate::writer::MAX_CHUNK_SIZE;
use crate::{ChannelKind, Damage, RecordError, Recording, SessionMetadata};

/// The most bytes one record, or one chunk (compressed or uncompressed), may
/// declare: 320 MiB.
///
/// Recordings are reviewed inside the live station's process, so a corrupt
/// or hostile length must not make the reader allocate without bound. The
/// writer ends a chunk once it holds [`RecorderOptions::chunk_size`]
/// (at most 256 MiB) uncompressed, after the message that crossed it, and
/// loadrig's messages and metadata records are far below 64 MiB: nothing
/// loadrig writes declares more. A larger length is refused before anything
/// is allocated for it ([`Damage::TooLarge`]).
///
/// [`RecorderOptions::chunk_size`]: crate::RecorderOptions::chunk_size
pub const MAX_RECORD_BYTES: u64 = MAX_CHUNK_SIZE + 64 * 1024 * 1024;

/// An MCAP record's opcode (1 byte) and length (u64).
pub(crate) const OPCODE_AND_LENGTH_BYTES: usize = 9;

/// One message's value with its MCAP log time.
#[derive(Debug, Clone, PartialEq)]
pub struct Stamped<T> {
    /// MCAP log time, ns since the Unix epoch (session start + `t_s`).
    pub log_time_ns: u64,
    /// The record.
    pub value: T,
}

/// One channel of a recording as the file declares it.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelInfo {
    /// MCAP channel id.
    pub id: u16,
    /// Topic, e.g. "/telemetry".
    pub topic: String,
    /// Schema name, e.g. "loadrig.TelemetrySample" (empty without a schema).
    pub schema_name: String,
    /// Schema encoding, "jsonschema" for loadrig's channels.
    pub schema_encoding: String,
    /// The schema itself (text; a JSON Schema for loadrig's channels).
    pub schema: String,
    /// Message encoding, "json" for loadrig's channels.
    pub message_encoding: String,
    /// Messages read on this channel (decodable or not).
    pub message_count: u64,
}

/// How completely a recording could be read.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReadStatus {
    /// The file ends with its MCAP summary and footer: the recorder finished
    /// it. False for a file cut short by a crash (or still being written).
    pub summary_present: bool,
    /// Why reading stopped before the end of the data, if it did: a crash
    /// cut the file (the complete chunks before the cut were read) or it is
    /// damaged from there on.
    pub stopped_early: Option<String>,
    /// Messages on loadrig's channels whose payload did not decode.
    pub undecodable_messages: u64,
    /// The first such decoding error, with its topic.
    pub first_decode_error: Option<String>,
    /// Messages on channels this crate does not know (skipped).
    pub unknown_messages: u64,
    /// Attachment records whose lengths did not add up (skipped).
    pub malformed_attachments: u64,
    /// What stopped the reading before the end of the data, when it was
    /// damage (a file cut short included): `stopped_early`, typed.
    pub damage: Option<Damage>,
}

impl Recording {
    /// Reads a recording: every complete chunk, in file order.
    ///
    /// A file cut short by a crash opens: what was flushed before the cut
    /// is there, and [`status`](Recording::status) says the summary was
    /// missing. Fails only when the file cannot be read, is not MCAP, or is
    /// damaged before anything after its header record
    /// ([`RecordError::Damaged`]; see [`from_bytes`](Recording::from_bytes)).
    pub fn open(path: impl AsRef<Path>) -> Result<Recording, RecordError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| RecordError::Open {
            path: path.to_path_buf(),
            source,
        })?;
        Recording::from_bytes(path, &bytes)
    }

    /// [`open`](Recording::open) for a file already in memory (`path` only names it).
    ///
    /// Reading stops at the first damage (see [`Damage`]): what was read
    /// before it is kept, and [`ReadStatus::damage`] says what and where.
    /// A chunk counts whole or not at all. When the damage comes before any
    /// record after the file's header, this fails with
    /// [`RecordError::Damaged`]. No declared length is allocated before it
    /// has been checked against the bytes the file holds and against
    /// [`MAX_RECORD_BYTES`].
    pub fn from_bytes(path: impl AsRef<Path>, bytes: &[u8]) -> Result<Recording, RecordError> {
        Recording::from_bytes_decoding(path.as_ref(), bytes, ChannelKind::ALL)
    }

    /// [`open`](Recording::open) that decodes the messages of `channels`
    /// only; the others are counted in [`channels`](Recording::channels)
    /// but not kept, so a long file costs memory only for what the caller
    /// uses. Metadata, attachments and the read's status are as `open`'s.
    pub fn open_channels(
        path: impl AsRef<Path>,
        channels: &[ChannelKind],
    ) -> Result<Recording, RecordError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| RecordError::Open {
            path: path.to_path_buf(),
            source,
        })?;
        Recording::from_bytes_decoding(path, &bytes, channels)
    }

    fn from_bytes_decoding(
        path: &Path,
        bytes: &[u8],
        channels: &[ChannelKind],
    ) -> Result<Recording, RecordError> {
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(RecordError::NotMcap {
                path: path.to_path_buf(),
                reason: if bytes.len() < mcap::MAGIC.len() {
                    format!("only {} bytes long", bytes.len())
                } else {
                    "it does not start with the MCAP magic bytes".into()
                },
            });
        }
        let mut reading = Reading::new(path, channels);
        reading.recording.status.summary_present = summary_present(bytes);

        match read_data_section(bytes, &mut reading) {
            Ok(DataSection::Ended) => {}
            Ok(DataSection::Unfinished) => {
                reading.recording.status.stopped_early = Some(
                    "the file ends before its data-end record: the recording was not finished"
                        .into(),
                );
            }
            Err(damage) if reading.records_after_header == 0 => {
                return Err(RecordError::Damaged {
                    path: path.to_path_buf(),
                    damage,
                });
            }
            Err(damage) => {
                let status = &mut reading.recording.status;
                status.stopped_early = Some(format!("{damage}; the records before it were read"));
                status.damage = Some(damage);
            }
        }
        Ok(reading.recording)
    }

    /// True when the file was finished cleanly and everything in it decoded.
    pub fn is_complete(&self) -> bool {
        self.status.summary_present
            && self.status.stopped_early.is_none()
            && self.status.undecodable_messages == 0
    }

    /// The session metadata written at the start (see [`SessionMetadata`]).
    pub fn session_metadata(&self) -> Result<SessionMetadata, RecordError> {
        SessionMetadata::from_records(&self.metadata)
    }

    /// Records the recorder dropped: from the `recorder` metadata record of a
    /// finished file, else from the last `/recorder` stats message (a lower
    /// bound for a file cut short), else `None`.
    pub fn dropped_records(&self) -> Option<u64> {
        self.metadata
            .get(names::RECORDER)
            .and_then(|m| m.get("dropped_records"))
            .and_then(|n| n.parse().ok())
            .or_else(|| self.recorder.last().map(|s| s.value.dropped_records))
    }

    /// Message counts by topic, as read.
    pub fn message_counts(&self) -> BTreeMap<String, u64> {
        self.channels
            .iter()
            .map(|c| (c.topic.clone(), c.message_count))
            .collect()
    }
}

/// The state of one read: the recording so far and the channels seen.
pub(crate) struct Reading {
    pub(crate) recording: Recording,
    /// Channel id -> (index into recording.channels, known loadrig channel).
    channels: HashMap<u16, (usize, Option<ChannelKind>)>,
    schemas: HashMap<u16, (String, String, String)>,
    /// Records read after the file's header record.
    records_after_header: u64,
    /// The channels whose messages are decoded (by [`ChannelKind::index`]);
    /// the others are counted only.
    decode: [bool; CHANNEL_COUNT],
}

impl Reading {
    /// A read of the file at `path` from nothing, decoding the messages of
    /// `channels` (the others are counted only).
    pub(crate) fn new(path: &Path, channels: &[ChannelKind]) -> Reading {
        let mut decode = [false; CHANNEL_COUNT];
        for c in channels {
            decode[c.index()] = true;
        }
        Reading {
            recording: Recording {
                path: path.to_path_buf(),
                ..Recording::default()
            },
            channels: HashMap::new(),
            schemas: HashMap::new(),
            records_after_header: 0,
            decode,
        }
    }
}

impl Reading {
    pub(crate) fn apply(&mut self, record: McapRecord<'_>) {
        let recording = &mut self.recording;
        match record {
            McapRecord::Schema { header, data } => {
                self.schemas.insert(
                    header.id,
                    (
                        header.name,
                        header.encoding,
                        String::from_utf8_lossy(&data).into_owned(),
                    ),
                );
            }
            McapRecord::Channel(channel) => {
                if self.channels.contains_key(&channel.id) {
                    return;
                }
                let (schema_name, schema_encoding, schema) = self
                    .schemas
                    .get(&channel.schema_id)
                    .cloned()
                    .unwrap_or_default();
                let kind = ChannelKind::from_topic(&channel.topic).filter(|kind| {
                    schema_name == kind.schema_name()
                        && channel.message_encoding == MESSAGE_ENCODING
                });
                self.channels
                    .insert(channel.id, (recording.channels.len(), kind));
                recording.channels.push(crate::ChannelInfo {
                    id: channel.id,
                    topic: channel.topic,
                    schema_name,
                    schema_encoding,
                    schema,
                    message_encoding: channel.message_encoding,
                    message_count: 0,
                });
            }
            McapRecord::Message { header, data } => {
                let Some(&(index, kind)) = self.channels.get(&header.channel_id) else {
                    recording.status.unknown_messages += 1;
                    return;
                };
                recording.channels[index].message_count += 1;
                let Some(kind) = kind else {
                    recording.status.unknown_messages += 1;
                    return;
                };
                if !self.decode[kind.index()] {
                    return;
                }
                if let Err(e) = recording.push_json(kind, header.log_time, &data) {
                    recording.status.undecodable_messages += 1;
                    if recording.status.first_decode_error.is_none() {
                        recording.status.first_decode_error = Some(format!(
                            "{} message at log time {} ns: {e}",
                            kind.topic(),
                            header.log_time
                        ));
                    }
                }
            }
            McapRecord::Metadata(metadata) => {
                recording.metadata.insert(metadata.name, metadata.metadata);
            }
            _ => {}
        }
    }
}

/// How the data section ended.
enum DataSection {
    /// At its data-end record (the summary section follows: it repeats what
    /// was read).
    Ended,
    /// At the end of the file or at a footer, without a data-end record.
    Unfinished,
}

/// The record types a recording is read from; the others are skipped
/// unparsed (mcap's parser can panic on a malformed attachment record).
const USED: [u8; 4] = [op::SCHEMA, op::CHANNEL, op::MESSAGE, op::METADATA];

/// Reads the records after the magic bytes up to the data-end record, each
/// length checked before it is used.
fn read_data_section(bytes: &[u8], reading: &mut Reading) -> Result<DataSection, Damage> {
    let mut at = mcap::MAGIC.len();
    while at < bytes.len() {
        let (opcode, body) = frame(bytes, at)?;
        let next = at + OPCODE_AND_LENGTH_BYTES + body.len();
        match opcode {
            op::DATA_END => return Ok(DataSection::Ended),
            op::FOOTER => return Ok(DataSection::Unfinished),
            op::CHUNK => {
                for record in read_chunk(&bytes[at..next], at as u64, body)? {
                    reading.apply(record);
                }
            }
            op::ATTACHMENT => match attachment(body) {
                // The recorder's own: read by `IndexedRecording::overview`.
                Some(a) if a.name == crate::overview::OVERVIEW_ATTACHMENT => {}
                Some(a) => reading.recording.attachments.push(a),
                None => reading.recording.status.malformed_attachments += 1,
            },
            _ if USED.contains(&opcode) => {
                let record = mcap::parse_record(opcode, body).map_err(|e| Damage::Malformed {
                    what: format!("{} record", record_name(opcode)),
                    at_byte: at as u64,
                    reason: e.to_string(),
                })?;
                reading.apply(record);
            }
            _ => {}
        }
        if opcode != op::HEADER {
            reading.records_after_header += 1;
        }
        at = next;
    }
    Ok(DataSection::Unfinished)
}

/// A file attached to a recording (an MCAP Attachment record).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AttachedFile {
    /// File name, e.g. "rig.toml".
    pub name: String,
    /// e.g. [`TOML_MEDIA_TYPE`](crate::TOML_MEDIA_TYPE), "text/csv".
    pub media_type: String,
    /// When it was attached, ns since the Unix epoch (MCAP log time).
    pub log_time_ns: u64,
    /// Its contents.
    pub data: Vec<u8>,
}

/// An attachment record's body, every length checked against the bytes
/// there (mcap's own parser is not used on these: it can panic on a short
/// one); None when it does not add up.
pub(crate) fn attachment(body: &[u8]) -> Option<AttachedFile> {
    fn take<'a>(b: &mut &'a [u8], n: usize) -> Option<&'a [u8]> {
        if b.len() < n {
            return None;
        }
        let (head, rest) = b.split_at(n);
        *b = rest;
        Some(head)
    }
    fn u64_le(b: &mut &[u8]) -> Option<u64> {
        take(b, 8)?.try_into().ok().map(u64::from_le_bytes)
    }
    fn string(b: &mut &[u8]) -> Option<String> {
        let n: [u8; 4] = take(b, 4)?.try_into().ok()?;
        let n = usize::try_from(u32::from_le_bytes(n)).ok()?;
        String::from_utf8(take(b, n)?.to_vec()).ok()
    }
    let mut b = body;
    let log_time_ns = u64_le(&mut b)?;
    let _create_time = u64_le(&mut b)?;
    let name = string(&mut b)?;
    let media_type = string(&mut b)?;
    let n = usize::try_from(u64_le(&mut b)?).ok()?;
    let data = take(&mut b, n)?.to_vec();
    // What is left is the CRC (4 bytes).
    (b.len() == 4).then_some(AttachedFile {
        name,
        media_type,
        log_time_ns,
        data,
    })
}

/// True when the file ends with a summary section, a footer record pointing
/// at it and the magic bytes: the recorder finished it.
pub(crate) fn summary_present(bytes: &[u8]) -> bool {
    summary_bounds(bytes).is_some()
}

/// Where the summary section starts and the footer record is, when the file
/// ends with a summary, a footer pointing at it and the magic bytes. Walks
/// the summary's records without parsing them (mcap's summary reader
/// parses every one).
pub(crate) fn summary_bounds(bytes: &[u8]) -> Option<(usize, usize)> {
    /// A footer record: opcode, length, summary start, summary offset start, CRC.
    const FOOTER_RECORD_BYTES: usize = OPCODE_AND_LENGTH_BYTES + 8 + 8 + 4;
    let footer_at = bytes
        .len()
        .checked_sub(mcap::MAGIC.len() + FOOTER_RECORD_BYTES)
        .filter(|&at| at >= mcap::MAGIC.len() && bytes.ends_with(mcap::MAGIC))?;
    let Ok((op::FOOTER, footer)) = frame(bytes, footer_at) else {
        return None;
    };
    let summary_start = footer
        .first_chunk::<8>()
        .map(|start| u64::from_le_bytes(*start))
        .and_then(|start| usize::try_from(start).ok())
        .filter(|&start| start >= mcap::MAGIC.len() && start < footer_at)?;
    let mut at = summary_start;
    while at < footer_at {
        let (_, body) = frame(bytes, at).ok()?;
        at += OPCODE_AND_LENGTH_BYTES + body.len();
    }
    (at == footer_at).then_some((summary_start, footer_at))
}

/// The opcode and body of the record at `at`, its declared length checked
/// against the bytes left in the file and against [`MAX_RECORD_BYTES`].
pub(crate) fn frame(bytes: &[u8], at: usize) -> Result<(u8, &[u8]), Damage> {
    let rest = bytes.get(at..).unwrap_or_default();
    let Some((&[opcode, l0, l1, l2, l3, l4, l5, l6, l7], body_and_more)) =
        rest.split_first_chunk::<OPCODE_AND_LENGTH_BYTES>()
    else {
        return Err(Damage::Truncated {
            what: "record header".into(),
            at_byte: at as u64,
            declared_bytes: OPCODE_AND_LENGTH_BYTES as u64,
            left_bytes: rest.len() as u64,
        });
    };
    let declared_bytes = u64::from_le_bytes([l0, l1, l2, l3, l4, l5, l6, l7]);
    let what = format!("{} record", record_name(opcode));
    if declared_bytes > MAX_RECORD_BYTES {
        return Err(Damage::TooLarge {
            what: format!("a {what}"),
            at_byte: at as u64,
            declared_bytes,
            limit_bytes: MAX_RECORD_BYTES,
        });
    }
    match usize::try_from(declared_bytes)
        .ok()
        .and_then(|n| body_and_more.get(..n))
    {
        Some(body) => Ok((opcode, body)),
        None => Err(Damage::Truncated {
            what,
            at_byte: at as u64,
            declared_bytes,
            left_bytes: body_and_more.len() as u64,
        }),
    }
}

/// The records of the chunk record `chunk` (opcode and length included) at
/// byte `at`, `body` its body. Its sizes are checked before anything is
/// decompressed; every record inside is bounded by the chunk's sizes.
pub(crate) fn read_chunk(
    chunk: &[u8],
    at: u64,
    body: &[u8],
) -> Result<Vec<McapRecord<'static>>, Damage> {
    let malformed = |reason: String| Damage::Malformed {
        what: "chunk".into(),
        at_byte: at,
        reason,
    };
    let header = match mcap::parse_record(op::CHUNK, body) {
        Ok(McapRecord::Chunk { header, .. }) => header,
        Ok(_) => return Err(malformed("it does not parse as a chunk".into())),
        Err(McapError::BadChunkLength { header, available }) => {
            return Err(malformed(format!(
                "it declares {header} bytes of compressed data but holds only {available}"
            )));
        }
        Err(e) => return Err(malformed(e.to_string())),
    };
    let compression = match header.compression.as_str() {
        "" => "uncompressed",
        "zstd" => "zstd",
        // mcap's lz4 is a C build for a format loadrig never writes: not
        // built. Such a file from another tool: `mcap compress` it to zstd.
        "lz4" => {
            return Err(malformed(
                "lz4 compression is not supported by this build (loadrig writes zstd or none); recompress the file with `mcap compress --compression zstd`".into(),
            ));
        }
        other => {
            return Err(malformed(format!(
                "unknown compression `{other}` (loadrig writes zstd or none)"
            )));
        }
    };
    if header.uncompressed_size > MAX_RECORD_BYTES {
        return Err(Damage::TooLarge {
            what: format!("a {compression} chunk (uncompressed)"),
            at_byte: at,
            declared_bytes: header.uncompressed_size,
            limit_bytes: MAX_RECORD_BYTES,
        });
    }
    // No record inside is longer than the chunk's uncompressed data, and the
    // chunk's header and compressed data are no longer than its record body
    // (the limit applies to them too, and caps the compressed bytes the
    // reader buffers for the decompressor).
    let limit_bytes = MAX_RECORD_BYTES.min(header.uncompressed_size.max(body.len() as u64));
    let limit = usize::try_from(limit_bytes).map_err(|_| {
        malformed(format!(
            "{limit_bytes} bytes do not fit this machine's memory"
        ))
    })?;
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(limit),
    );
    let mut rest = chunk;
    let mut records = Vec::new();
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| chunk_damage(e, at, compression, limit_bytes))? {
            LinearReadEvent::ReadRequest(wanted) => {
                let (now, later) = rest.split_at(wanted.min(rest.len()));
                reader.insert(now.len()).copy_from_slice(now);
                reader.notify_read(now.len());
                rest = later;
            }
            LinearReadEvent::Record { opcode, .. } if !USED.contains(&opcode) => {}
            LinearReadEvent::Record { opcode, data } => {
                let record = mcap::parse_record(opcode, data)
                    .map_err(|e| malformed(format!("its {} record: {e}", record_name(opcode))))?;
                records.push(record.into_owned());
            }
        }
    }
    Ok(records)
}

/// What an error of mcap's reader inside the chunk at `at` means.
fn chunk_damage(e: McapError, at: u64, compression: &str, limit_bytes: u64) -> Damage {
    let malformed = |reason: String| Damage::Malformed {
        what: format!("{compression} chunk"),
        at_byte: at,
        reason,
    };
    match e {
        McapError::BadChunkCrc { saved, calculated } => Damage::BadCrc {
            at_byte: at,
            stored: saved,
            computed: calculated,
        },
        McapError::RecordTooLarge { opcode, len } if len > MAX_RECORD_BYTES => Damage::TooLarge {
            what: format!("a {} record inside a chunk", record_name(opcode)),
            at_byte: at,
            declared_bytes: len,
            limit_bytes: MAX_RECORD_BYTES,
        },
        McapError::RecordTooLarge { opcode, len } => malformed(format!(
            "a {} record inside it declares {len} bytes, more than the chunk's {limit_bytes}",
            record_name(opcode)
        )),
        McapError::ChunkTooLarge(len) => malformed(format!(
            "it needs {len} bytes at once, more than its declared {limit_bytes}"
        )),
        McapError::UnexpectedEof | McapError::UnexpectedEoc => {
            malformed("a record inside it runs past the chunk's end".into())
        }
        e => malformed(e.to_string()),
    }
}

/// The record type of an opcode, for people.
pub(crate) fn record_name(opcode: u8) -> &'static str {
    match opcode {
        op::HEADER => "header",
        op::FOOTER => "footer",
        op::SCHEMA => "schema",
        op::CHANNEL => "channel",
        op::MESSAGE => "message",
        op::CHUNK => "chunk",
        op::MESSAGE_INDEX => "message index",
        op::CHUNK_INDEX => "chunk index",
        op::ATTACHMENT => "attachment",
        op::ATTACHMENT_INDEX => "attachment index",
        op::STATISTICS => "statistics",
        op::METADATA => "metadata",
        op::METADATA_INDEX => "metadata index",
        op::SUMMARY_OFFSET => "summary offset",
        op::DATA_END => "data end",
        _ => "unknown",
    }
}
