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
    InvalidOptions { reason: String },

    /// `SessionMetadata::extra` uses a name the recorder writes itself.
    #[error(
        "metadata record name `{name}` is reserved for the recorder's own records; rename that entry of SessionMetadata::extra"
    )]
    ReservedMetadataName { name: String },

    /// The recording file (or its folder) could not be created.
    #[error(
        "cannot create the recording {}: {source}; check that the folder is writable and that no file of that name exists (recordings are never overwritten)",
        path.display()
    )]
    Create {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// Writing the start of the file (header, schemas, metadata) failed.
    #[error(
        "cannot write the start of the recording {}: {message}; check free disk space and permissions",
        path.display()
    )]
    Start { path: PathBuf, message: String },

    /// The writer thread could not be started.
    #[error(
        "cannot start the recorder's writer thread: {source}; the system is out of threads or memory"
    )]
    Thread {
        #[source]
        source: std::io::Error,
    },

    /// The queue in front of the writer was full: the record was dropped and counted.
    #[error(
        "the recording queue is full ({capacity} records): the record was dropped and counted; the writer falls behind (slow disk?), raise RecorderOptions::queue_capacity or record less"
    )]
    QueueFull { capacity: usize },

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
    Write { path: PathBuf, message: String },

    /// The writer thread panicked (a bug): the file keeps what was flushed.
    #[error(
        "the recorder's writer thread panicked; the file keeps what was flushed before (open it with Recording::open); please report this bug"
    )]
    WriterPanicked,

    /// The recording could not be read from disk.
    #[error("cannot read the recording {}: {source}; check the path and permissions", path.display())]
    Open {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// The file is not an MCAP file at all.
    #[error("{} is not an MCAP recording ({reason}); pick a .mcap file written by loadrig", path.display())]
    NotMcap { path: PathBuf, reason: String },

    /// The file is damaged before anything of the recording could be read
    /// (a damaged file with readable records before the damage opens, and
    /// [`ReadStatus::damage`](crate::ReadStatus::damage) says what stopped the reading).
    #[error("{} holds nothing readable: {damage}", path.display())]
    Damaged { path: PathBuf, damage: Damage },

    /// The file has no summary to open it by (it was not finished):
    /// read it whole with `Recording::open`.
    #[error(
        "{} cannot be opened by its index: {reason}; it is read whole instead (Recording::open)",
        path.display()
    )]
    NoIndex { path: PathBuf, reason: String },

    /// The overview attachment does not read.
    #[error(
        "the overview attached to {} is unusable: {reason}; the recording can still be read whole (Recording::open)",
        path.display()
    )]
    BadOverview { path: PathBuf, reason: String },

    /// The metadata records do not have the layout `SessionMetadata` expects.
    #[error(
        "the recording's session metadata is unusable: {reason}; the file was not written by loadrig-record, or by an incompatible version"
    )]
    BadMetadata { reason: String },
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
        what: String,
        at_byte: u64,
        declared_bytes: u64,
        left_bytes: u64,
    },

    /// A record or chunk declares a length no loadrig recording holds in
    /// one piece (see [`MAX_RECORD_BYTES`](crate::MAX_RECORD_BYTES)); it was
    /// neither allocated nor read.
    #[error(
        "the file declares {what} of {declared_bytes} bytes at byte {at_byte}, more than the {limit_bytes} bytes a loadrig recording holds in one record or chunk: the file is corrupt or not a loadrig recording"
    )]
    TooLarge {
        what: String,
        at_byte: u64,
        declared_bytes: u64,
        limit_bytes: u64,
    },

    /// A chunk's contents do not match the CRC stored with it; none of its
    /// records were used.
    #[error(
        "the chunk at byte {at_byte} fails its CRC check (stored {stored:#010x}, computed {computed:#010x}): the file is damaged from there on"
    )]
    BadCrc {
        at_byte: u64,
        stored: u32,
        computed: u32,
    },

    /// A record does not parse: the file is corrupt there.
    #[error(
        "the {what} at byte {at_byte} is malformed ({reason}): the file is corrupt from there on or not a loadrig recording"
    )]
    Malformed {
        what: String,
        at_byte: u64,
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
