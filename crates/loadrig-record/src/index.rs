//! Reading a finished recording through its summary and index, memory
//! mapped: the overview, the metadata and the attachments without touching
//! the data, and the messages of a time range by reading only the chunks
//! that cover it.
//!
//! A file without a summary (cut short by a crash, or still being written)
//! has no index: [`IndexedRecording::open`] refuses it with
//! [`RecordError::NoIndex`] and the caller falls back to the scan of
//! [`Recording::open`].

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::records::{ChunkIndex, Record as McapRecord, op};

use crate::overview::{OVERVIEW_ATTACHMENT, Overview};
use crate::reader::{self, Reading};
use crate::{ChannelKind, Damage, RecordError, Recording};

/// A finished recording opened through its summary: what review needs to
/// open a long file at once.
pub struct IndexedRecording {
    map: memmap2::Mmap,
    /// Metadata, attachments (the overview left out), channels with their
    /// message counts from the summary's statistics; no messages.
    head: Recording,
    /// Where the summary's schema and channel records are (opcode, body
    /// bytes), to start each range read.
    declarations: Vec<(u8, std::ops::Range<usize>)>,
    /// The chunks with messages, by start time.
    chunks: Vec<ChunkIndex>,
    /// Where the overview attachment record is.
    overview_at: Option<usize>,
    /// The log time of session time 0, ns since the Unix epoch.
    start_log_time_ns: u64,
}

impl std::fmt::Debug for IndexedRecording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IndexedRecording")
            .field("path", &self.head.path)
            .field("bytes", &self.map.len())
            .field("chunks", &self.chunks.len())
            .finish_non_exhaustive()
    }
}

impl IndexedRecording {
    /// Maps the file and reads its summary, its metadata records and its
    /// attachments. Fails with [`RecordError::NoIndex`] for a file that
    /// was not finished (read it with [`Recording::open`] instead).
    ///
    /// The file is mapped, not read: a finished recording is never written
    /// again by loadrig. (Another program shortening the file while it is
    /// mapped would end this process: the platform's rule for mapped files.)
    pub fn open(path: impl AsRef<Path>) -> Result<IndexedRecording, RecordError> {
        let path = path.as_ref();
        let io = |source| RecordError::Open {
            path: path.to_path_buf(),
            source,
        };
        let file = std::fs::File::open(path).map_err(io)?;
        // SAFETY: the map is read only, and a finished recording is not
        // modified by loadrig (the recorder creates a new file per session
        // and never reopens one); see the note above on other programs.
        #[allow(unsafe_code)]
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(io)?;
        Self::from_map(path, map)
    }

    fn from_map(path: &Path, map: memmap2::Mmap) -> Result<IndexedRecording, RecordError> {
        let bytes: &[u8] = &map;
        let no_index = |reason: &str| RecordError::NoIndex {
            path: path.to_path_buf(),
            reason: reason.to_string(),
        };
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(RecordError::NotMcap {
                path: path.to_path_buf(),
                reason: "it does not start with the MCAP magic bytes".into(),
            });
        }
        let (summary_start, footer_at) = reader::summary_bounds(bytes)
            .ok_or_else(|| no_index("the file has no summary: it was not finished"))?;

        let mut reading = Reading::new(path, ChannelKind::ALL);
        let mut declarations = Vec::new();
        let mut chunks = Vec::new();
        let mut metadata_at = Vec::new();
        let mut attachments_at = Vec::new();
        let mut counts = BTreeMap::new();
        let mut at = summary_start;
        while at < footer_at {
            let (opcode, body) =
                reader::frame(bytes, at).map_err(|damage| damaged(path, damage))?;
            let here = at;
            at += reader::OPCODE_AND_LENGTH_BYTES + body.len();
            if !matches!(
                opcode,
                op::SCHEMA
                    | op::CHANNEL
                    | op::CHUNK_INDEX
                    | op::METADATA_INDEX
                    | op::ATTACHMENT_INDEX
                    | op::STATISTICS
            ) {
                continue;
            }
            let what = format!("{} record of the summary", reader::record_name(opcode));
            let record = parse(path, opcode, body, here as u64, &what)?;
            match record {
                McapRecord::Schema { .. } | McapRecord::Channel(_) => {
                    reading.apply(record);
                    let body_at = here + reader::OPCODE_AND_LENGTH_BYTES;
                    declarations.push((opcode, body_at..at));
                }
                McapRecord::ChunkIndex(c) => chunks.push(c),
                McapRecord::MetadataIndex(m) => metadata_at.push(m.offset),
                McapRecord::AttachmentIndex(a) => attachments_at.push((a.offset, a.name)),
                McapRecord::Statistics(s) => counts = s.channel_message_counts,
                _ => {}
            }
        }
        for offset in metadata_at {
            let at = offset_in(bytes, offset).map_err(|d| damaged(path, d))?;
            match reader::frame(bytes, at).map_err(|d| damaged(path, d))? {
                (op::METADATA, body) => {
                    reading.apply(parse(path, op::METADATA, body, offset, "metadata record")?);
                }
                _ => return Err(damaged(path, not_at(offset, "metadata record"))),
            }
        }
        let mut overview_at = None;
        for (offset, name) in attachments_at {
            let at = offset_in(bytes, offset).map_err(|d| damaged(path, d))?;
            if name == OVERVIEW_ATTACHMENT {
                overview_at = Some(at);
                continue;
            }
            match reader::frame(bytes, at) {
                Ok((op::ATTACHMENT, body)) => match reader::attachment(body) {
                    Some(a) => reading.recording.attachments.push(a),
                    None => reading.recording.status.malformed_attachments += 1,
                },
                _ => reading.recording.status.malformed_attachments += 1,
            }
        }
        let mut head = reading.recording;
        for c in &mut head.channels {
            c.message_count = counts.get(&c.id).copied().unwrap_or(0);
        }
        head.status.summary_present = true;
        chunks.retain(|c| c.message_end_time >= c.message_start_time && c.message_end_time > 0);
        chunks.sort_by_key(|c| c.message_start_time);
        let start_log_time_ns = head
            .session_metadata()
            .map(|m| m.start_time_unix_ns())
            .ok()
            .or_else(|| chunks.first().map(|c| c.message_start_time))
            .unwrap_or(0);
        Ok(IndexedRecording {
            map,
            head,
            declarations,
            chunks,
            overview_at,
            start_log_time_ns,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.head.path
    }

    /// The file's size, bytes.
    pub fn file_bytes(&self) -> u64 {
        self.map.len() as u64
    }

    /// Everything but the messages: metadata, attachments, the channels
    /// with their message counts.
    pub fn head(&self) -> &Recording {
        &self.head
    }

    /// Messages on `channel`, from the summary's statistics.
    pub fn message_count(&self, channel: ChannelKind) -> u64 {
        self.head
            .channels
            .iter()
            .filter(|c| c.topic == channel.topic())
            .map(|c| c.message_count)
            .sum()
    }

    /// The session time covered by messages, s: (first, last).
    pub fn time_span_s(&self) -> Option<(f64, f64)> {
        let first = self.chunks.iter().map(|c| c.message_start_time).min()?;
        let last = self.chunks.iter().map(|c| c.message_end_time).max()?;
        Some((self.session_s(first), self.session_s(last)))
    }

    fn session_s(&self, log_time_ns: u64) -> f64 {
        (log_time_ns as f64 - self.start_log_time_ns as f64) * 1e-9
    }

    /// The overview the recorder attached when it finished, if it did
    /// (files written before overviews have none).
    pub fn overview(&self) -> Result<Option<Overview>, RecordError> {
        let Some(at) = self.overview_at else {
            return Ok(None);
        };
        let bad = |reason: String| RecordError::BadOverview {
            path: self.head.path.clone(),
            reason,
        };
        match reader::frame(&self.map, at) {
            Ok((op::ATTACHMENT, body)) => {
                let a = reader::attachment(body)
                    .ok_or_else(|| bad("its lengths do not add up".into()))?;
                Overview::from_json(&a.data)
                    .map(Some)
                    .map_err(|e| bad(e.to_string()))
            }
            Ok(_) => Err(bad(format!("no attachment record at byte {at}"))),
            Err(damage) => Err(bad(damage.to_string())),
        }
    }

    /// Bytes of chunk data covering session times `[t0_s, t1_s]`: what
    /// [`read_range`](IndexedRecording::read_range) would read.
    pub fn range_bytes(&self, t0_s: f64, t1_s: f64) -> u64 {
        self.chunks_in(t0_s, t1_s).map(|c| c.chunk_length).sum()
    }

    fn chunks_in(&self, t0_s: f64, t1_s: f64) -> impl Iterator<Item = &ChunkIndex> {
        let log_time = |t_s| crate::writer::log_time_ns(self.start_log_time_ns, t_s);
        let (a, b) = (log_time(t0_s), log_time(t1_s));
        self.chunks
            .iter()
            .filter(move |c| c.message_start_time <= b && c.message_end_time >= a)
    }

    /// The messages of the chunks that cover session times `[t0_s, t1_s]`
    /// (whole chunks: a little before and after the range too), decoded
    /// for the `channels` given only (the others are counted in the
    /// channel list). A damaged chunk is skipped: the others are read, and
    /// [`ReadStatus::damage`](crate::ReadStatus::damage) names the first.
    pub fn read_range(&self, t0_s: f64, t1_s: f64, channels: &[ChannelKind]) -> Recording {
        let mut reading = Reading::new(&self.head.path, channels);
        let bytes: &[u8] = &self.map;
        for (opcode, body) in &self.declarations {
            // Parsed once already when the file was opened.
            if let Ok(record) = mcap::parse_record(*opcode, &bytes[body.clone()]) {
                reading.apply(record);
            }
        }
        reading.recording.metadata = self.head.metadata.clone();
        reading.recording.status.summary_present = true;
        let mut skipped = 0u64;
        for c in self.chunks_in(t0_s, t1_s) {
            let result = offset_in(bytes, c.chunk_start_offset).and_then(|at| {
                let (opcode, body) = reader::frame(bytes, at)?;
                if opcode != op::CHUNK {
                    return Err(not_at(c.chunk_start_offset, "chunk"));
                }
                let end = at + reader::OPCODE_AND_LENGTH_BYTES + body.len();
                reader::read_chunk(&bytes[at..end], at as u64, body)
            });
            match result {
                Ok(records) => records.into_iter().for_each(|r| reading.apply(r)),
                Err(damage) => {
                    skipped += 1;
                    let status = &mut reading.recording.status;
                    if status.damage.is_none() {
                        status.stopped_early = Some(format!("{damage}; that chunk was skipped"));
                        status.damage = Some(damage);
                    }
                }
            }
        }
        if skipped > 1
            && let Some(why) = &mut reading.recording.status.stopped_early
        {
            why.push_str(&format!(" ({skipped} chunks in all)"));
        }
        reading.recording
    }
}

/// `body` parsed as an MCAP record of type `opcode`; a failure is damage
/// to `what` at `at_byte`.
fn parse<'a>(
    path: &Path,
    opcode: u8,
    body: &'a [u8],
    at_byte: u64,
    what: &str,
) -> Result<McapRecord<'a>, RecordError> {
    mcap::parse_record(opcode, body).map_err(|e| {
        damaged(
            path,
            Damage::Malformed {
                what: what.to_string(),
                at_byte,
                reason: e.to_string(),
            },
        )
    })
}

fn damaged(path: &Path, damage: Damage) -> RecordError {
    RecordError::Damaged {
        path: PathBuf::from(path),
        damage,
    }
}

fn not_at(offset: u64, what: &str) -> Damage {
    Damage::Malformed {
        what: format!("index entry for a {what}"),
        at_byte: offset,
        reason: format!("there is no {what} record at that byte"),
    }
}

/// A byte offset from the index, checked against the file.
fn offset_in(bytes: &[u8], offset: u64) -> Result<usize, Damage> {
    usize::try_from(offset)
        .ok()
        .filter(|&at| at >= mcap::MAGIC.len() && at < bytes.len())
        .ok_or(Damage::Malformed {
            what: "index entry".into(),
            at_byte: offset,
            reason: format!("it points past the end of the {}-byte file", bytes.len()),
        })
}
