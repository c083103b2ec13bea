//! loadrig's session recordings: one MCAP file per session.
//!
//! - [`Recorder::create`] opens a file, writes the channels' JSON Schemas and
//!   the [`SessionMetadata`], and starts a writer thread behind a bounded
//!   queue. The [`RecorderHandle`] it returns is cheap to clone;
//!   [`RecorderHandle::record`] never blocks: when the queue is full the
//!   record is dropped and counted.
//! - The writer ends a zstd-compressed chunk and writes it out at least every
//!   [`RecorderOptions::flush_interval`] (1 s): a crash loses at most about
//!   that much.
//! - [`Recording::open`] reads a file back into typed vectors, also a file
//!   cut short by a crash. Every length the file declares is checked against
//!   the bytes it holds and [`MAX_RECORD_BYTES`] before it is used: a corrupt
//!   or hostile file is an error ([`Damage`]), never a huge allocation.
//!
//! - When it finishes, the recorder attaches an [`Overview`] (min and max of
//!   the plotted signals per time bucket); [`IndexedRecording::open`] maps
//!   a finished file and reads its summary, metadata and overview without
//!   the data, and [`IndexedRecording::read_range`] the chunks of one time
//!   range: a long recording opens at once.
//!
//! One channel per record type (see [`ChannelKind`]); payloads are JSON
//! (message encoding "json") with a JSON Schema per channel (schema encoding
//! "jsonschema"), so Foxglove and the other MCAP tools open the files as they
//! are.
//!
//! ```no_run
//! use loadrig_record::{Event, Recorder, RecorderOptions, Recording, SessionMetadata};
//!
//! # fn main() -> Result<(), loadrig_record::RecordError> {
//! let path = loadrig_record::default_path("logs".as_ref(), "sim");
//! let recorder = Recorder::create(&path, RecorderOptions::default(), SessionMetadata::new("sim"))?;
//! recorder.record(Event { t_s: 0.0, kind: "note".into(), detail: "hello".into() });
//! let summary = recorder.finish()?;
//! assert_eq!(summary.dropped_records, 0);
//! let recording = Recording::open(&path)?;
//! assert_eq!(recording.events.len(), 1);
//! # Ok(())
//! # }
//! ```

mod error;
mod index;
mod metadata;
mod nan;
pub mod overview;
mod reader;
mod records;
mod schema;
mod writer;

pub use error::{Damage, RecordError};
pub use index::IndexedRecording;
pub use metadata::{
    SessionMetadata, compact_utc, default_path, default_path_at, names as metadata_names,
    rfc3339_utc,
};
pub use overview::Overview;
pub use reader::{AttachedFile, ChannelInfo, MAX_RECORD_BYTES, ReadStatus, Stamped};
pub use records::{
    ArcInternals, ChannelKind, Event, FoxgloveTime, GainChange, LinkStats, LogMessage, LowerLoop,
    ObserverState, OperatorCommand, Record, RecorderStats, Recording, SetPointSample, SimCan,
    SimTruth, TelemetrySample, TestMark, codes, log_level,
};
pub use schema::{MESSAGE_ENCODING, SCHEMA_ENCODING};
pub use writer::{
    Compression, FileAttachment, Mirror, Recorder, RecorderHandle, RecorderOptions,
    RecordingSummary, TOML_MEDIA_TYPE, normal_scheduling,
};
