use std::path::PathBuf;

/// Everything that can go wrong while recording or reading a recording.
/// Each message says what went wrong and what to do about it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    /// The options make no sense.
    #[error(
        "invalid recorder options: {reason}; fix the RecorderOptions passed to Recorder::create"
    )]
    InvalidOptions {
        /// Which option is wrong and what it must be.
        reason: String,
    },

    /// `SessionMetadata::extra` uses a name the recorder writes itself.
    #[error(
        "metadata record name `{name}` is reserved for the recorder's own records; rename that entry of SessionMetadata::extra"
    )]
    ReservedMetadataName {
        /// The offending record name, e.g. "session".
        name: String,
    },

    /// The recording file (or its folder) could not be created.
    #[error(
        "cannot create the recording {}: {source}; check that the folder is writable and that no file of that name exists (recordings are never overwritten)",
        path.display()
    )]
    Create {
        /// The recording that was to be made.
        path: PathBuf,
        /// Why creating it (or its folder) failed.
        #[source]
        source: std::io::Error,
    },

    /// Writing the start of the file (header, schemas, metadata) failed.
    #[error(
        "cannot write the start of the recording {}: {message}; check free disk space and permissions",
        path.display()
    )]
    Start {
        /// The recording being started.
        path: PathBuf,
        /// Why the write failed.
        message: String,
    },

    /// The writer thread could not be started.
    #[error(
        "cannot start the recorder's writer thread: {source}; the system is out of threads or memory"
    )]
    Thread {
        /// Why the thread could not be spawned.
        #[source]
        source: std::io::Error,
    },

    /// The queue in front of the writer was full: the record was dropped and counted.
    #[error(
        "the recording queue is full ({capacity} records): the record was dropped and counted; the writer falls behind (slow disk?), raise RecorderOptions::queue_capacity or record less"
    )]
    QueueFull {
        /// The queue's capacity, records.
        capacity: usize,
    },

    /// The recorder has finished (or its writer thread stopped): the record was dropped and counted.
    #[error(
        "the recorder has finished or its writer thread stopped: the record was dropped and counted; create a new Recorder to record again"
    )]
    Closed,

    /// Writing to the recording failed after it had started.
    #[error(
        "writing the recording {} failed: {message}; the file keeps everything flushed before the failure (open it with Recording::open); check free disk space",
        path.display()
    )]
    Write {
        /// The recording being written.
        path: PathBuf,
        /// Why the write (or flush, or summary) failed.
        message: String,
    },

    /// The writer thread panicked (a bug): the file keeps what was flushed.
    #[error(
        "the recorder's writer thread panicked; the file keeps what was flushed before (open it with Recording::open); please report this bug"
    )]
    WriterPanicked,

    /// The recording could not be read from disk.
    #[error("cannot read the recording {}: {source}; check the path and permissions", path.display())]
    Open {
        /// The file that could not be read.
        path: PathBuf,
        /// Why opening or reading it failed.
        #[source]
        source: std::io::Error,
    },

    /// The file is not an MCAP file at all.
    #[error("{} is not an MCAP recording ({reason}); pick a .mcap file written by loadrig", path.display())]
    NotMcap {
        /// The file read.
        path: PathBuf,
        /// Why it is not MCAP (too short, no MCAP magic bytes).
        reason: String,
    },

    /// The file is damaged before anything of the recording could be read
    /// (a damaged file with readable records before the damage opens, and
    /// [`ReadStatus::damage`](crate::ReadStatus::damage) says what stopped the reading).
    #[error("{} holds nothing readable: {damage}", path.display())]
    Damaged {
        /// The file read.
        path: PathBuf,
        /// What stopped the reading, and where.
        damage: Damage,
    },

    /// The file has no summary to open it by (it was not finished):
    /// read it whole with `Recording::open`.
    #[error(
        "{} cannot be opened by its index: {reason}; it is read whole instead (Recording::open)",
        path.display()
    )]
    NoIndex {
        /// The file read.
        path: PathBuf,
        /// What is missing or wrong in its summary.
        reason: String,
    },

    /// The overview attachment does not read.
    #[error(
        "the overview attached to {} is unusable: {reason}; the recording can still be read whole (Recording::open)",
        path.display()
    )]
    BadOverview {
        /// The recording the overview is attached to.
        path: PathBuf,
        /// What is wrong with the attachment or its JSON.
        reason: String,
    },

    /// The metadata records do not have the layout `SessionMetadata` expects.
    #[error(
        "the recording's session metadata is unusable: {reason}; the file was not written by loadrig-record, or by an incompatible version"
    )]
    BadMetadata {
        /// The record or key that is missing or does not parse.
        reason: String,
    },
}

/// What stopped the reading of a recording before its end, and where.
///
/// Byte offsets count from the start of the file; for a record inside a
/// chunk they name the chunk.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum Damage {
    /// The file ends inside a record: it was cut short (a crash, or a copy
    /// taken while the recorder was writing).
    #[error(
        "the file ends {left_bytes} bytes into the {declared_bytes}-byte {what} at byte {at_byte}: it was cut short there (a crash, or a copy taken while recording)"
    )]
    Truncated {
        /// The record cut, e.g. "record header", "Chunk record".
        what: String,
        /// Where that record starts, bytes.
        at_byte: u64,
        /// Its length as declared, bytes.
        declared_bytes: u64,
        /// What the file holds of it, bytes (fewer than declared).
        left_bytes: u64,
    },

    /// A record or chunk declares a length no loadrig recording holds in
    /// one piece (see [`MAX_RECORD_BYTES`](crate::MAX_RECORD_BYTES)); it was
    /// neither allocated nor read.
    #[error(
        "the file declares {what} of {declared_bytes} bytes at byte {at_byte}, more than the {limit_bytes} bytes a loadrig recording holds in one record or chunk: the file is corrupt or not a loadrig recording"
    )]
    TooLarge {
        /// The record or chunk, e.g. "a zstd chunk (uncompressed)".
        what: String,
        /// Where it starts, bytes.
        at_byte: u64,
        /// The length it declares, bytes.
        declared_bytes: u64,
        /// The most a record or chunk may hold, bytes ([`MAX_RECORD_BYTES`](crate::MAX_RECORD_BYTES)).
        limit_bytes: u64,
    },

    /// A chunk's contents do not match the CRC stored with it; none of its
    /// records were used.
    #[error(
        "the chunk at byte {at_byte} fails its CRC check (stored {stored:#010x}, computed {computed:#010x}): the file is damaged from there on"
    )]
    BadCrc {
        /// Where the chunk starts, bytes.
        at_byte: u64,
        /// The CRC-32 stored with the chunk.
        stored: u32,
        /// The CRC-32 of its contents as read.
        computed: u32,
    },

    /// A record does not parse: the file is corrupt there.
    #[error(
        "the {what} at byte {at_byte} is malformed ({reason}): the file is corrupt from there on or not a loadrig recording"
    )]
    Malformed {
        /// The record, chunk or index entry that does not parse.
        what: String,
        /// Where it starts (for an index entry, the offset it points to), bytes.
        at_byte: u64,
        /// What is wrong with it.
        reason: String,
    },
}

impl Damage {
    /// True when the file was merely cut short (what a crash leaves), not
    /// corrupt.
    pub fn is_truncation(&self) -> bool {
        matches!(self, Damage::Truncated { .. })
    }
}
