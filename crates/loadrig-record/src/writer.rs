//! The recorder: a bounded queue in front of a writer thread that owns the
//! MCAP file.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, OnceLock, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

use mcap::records::{MessageHeader, Metadata};

use crate::metadata::{names, rfc3339_utc};
use crate::records::CHANNEL_COUNT;
use crate::schema::{MESSAGE_ENCODING, SCHEMA_ENCODING};
use crate::{ChannelKind, LogMessage, Record, RecordError, RecorderStats, SessionMetadata};

/// How often the writer adds a `/recorder` stats message (at most).
const STATS_PERIOD: Duration = Duration::from_secs(1);
/// Largest chunk size accepted (a chunk is held in memory until complete).
pub(crate) const MAX_CHUNK_SIZE: u64 = 256 * 1024 * 1024;
/// Buffer between the MCAP writer and the file.
const FILE_BUFFER: usize = 256 * 1024;

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub enum Compression {
    /// zstd (the default): small files, fast enough for the station's rates.
    #[default]
    Zstd,
    /// No compression.
    None,
}

/// How the recorder writes.
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderOptions {
    /// Records the queue in front of the writer thread holds; when it is
    /// full, records are dropped (and counted) instead of blocking the
    /// caller. Default 16384 (over 2 s of a 1 kHz session's six channels).
    pub queue_capacity: usize,
    /// The writer ends the current chunk and writes it to the file at least
    /// this often, so a crash loses at most about this much. Default 1 s.
    pub flush_interval: Duration,
    /// Target uncompressed chunk size, bytes (a chunk also ends at each
    /// flush). Default 1 MiB.
    pub chunk_size: u64,
    /// Chunk compression. Default zstd.
    pub compression: Compression,
    /// Compression level, 0 for the library's default (zstd 3). Default 1:
    /// for the station's JSON, zstd 1 compresses about as well as 3 at
    /// about 1.5× the speed.
    pub compression_level: u32,
    /// Also `fsync` the data at each flush, so that a power cut (not just a
    /// crash of the station) loses at most one flush interval. Default true.
    pub sync_to_disk: bool,
    /// Every record handed on, once written, to a live consumer (the
    /// Foxglove bridge) while it is switched on; None by default.
    pub mirror: Option<Mirror>,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            queue_capacity: 16_384,
            flush_interval: Duration::from_secs(1),
            chunk_size: 1024 * 1024,
            compression: Compression::Zstd,
            compression_level: 1,
            sync_to_disk: true,
            mirror: None,
        }
    }
}

impl RecorderOptions {
    fn validate(&self) -> Result<(), RecordError> {
        let reason = if self.queue_capacity == 0 {
            "queue_capacity is 0; use at least 1 (default 16384)"
        } else if self.flush_interval.is_zero() {
            "flush_interval is 0; use a positive interval (default 1 s)"
        } else if self.chunk_size == 0 || self.chunk_size > MAX_CHUNK_SIZE {
            "chunk_size must be between 1 byte and 256 MiB (default 1 MiB): the writer keeps a chunk in memory"
        } else {
            return Ok(());
        };
        Err(RecordError::InvalidOptions {
            reason: reason.into(),
        })
    }
}

/// What [`RecorderHandle::finish`] reports.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingSummary {
    /// The file written.
    pub path: PathBuf,
    /// Messages written per topic, every channel listed (`/recorder` included).
    pub messages_per_topic: BTreeMap<String, u64>,
    /// Messages written on all channels (`/recorder` included).
    pub messages_written: u64,
    /// Records dropped (queue full, recorder closed, or a write failure).
    pub dropped_records: u64,
    /// Size of the finished file, bytes.
    pub file_size_bytes: u64,
    /// From the first to the last message's log time.
    pub duration: Duration,
    /// Wall-clock time from `Recorder::create` to the end of `finish`.
    pub wall_time: Duration,
}

/// Creates recordings.
#[derive(Debug)]
pub struct Recorder;

impl Recorder {
    /// Creates the file at `path` (and its folder), writes the header, the
    /// channels' schemas and `metadata`, flushes them to disk and starts the
    /// writer thread. Never overwrites an existing file.
    pub fn create(
        path: impl AsRef<Path>,
        options: RecorderOptions,
        metadata: SessionMetadata,
    ) -> Result<RecorderHandle, RecordError> {
        let path = path.as_ref().to_path_buf();
        options.validate()?;
        let metadata_records = metadata.to_records()?;
        let start_time = metadata.start_time;
        // The rig and gain files as attachments too, so that tools that
        // list attachments (Foxglove, `mcap list attachments`) show them.
        let mut attachments = Vec::new();
        if !metadata.rig_config_toml.is_empty() {
            attachments.push(FileAttachment {
                name: "rig.toml".into(),
                media_type: TOML_MEDIA_TYPE.into(),
                t_s: 0.0,
                data: metadata.rig_config_toml.clone().into_bytes(),
            });
        }
        if !metadata.gains_text.is_empty() {
            let format = if metadata.gains_format.is_empty() {
                "txt"
            } else {
                metadata.gains_format.as_str()
            };
            attachments.push(FileAttachment {
                name: format!("gains.{format}"),
                media_type: if format == "toml" {
                    TOML_MEDIA_TYPE.into()
                } else {
                    "text/plain".into()
                },
                t_s: 0.0,
                data: metadata.gains_text.clone().into_bytes(),
            });
        }

        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| RecordError::Create {
                path: path.clone(),
                source,
            })?;
        }
        let create_error = |source| RecordError::Create {
            path: path.clone(),
            source,
        };
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(create_error)?;
        let sync_handle = file.try_clone().map_err(create_error)?;

        let shared = Arc::new(Shared::default());
        let sink = Sink::start(
            &path,
            file,
            sync_handle,
            &options,
            &FileStart {
                start_time,
                metadata: &metadata_records,
                attachments: &attachments,
            },
            Arc::clone(&shared),
        )
        .map_err(|e| RecordError::Start {
            path: path.clone(),
            message: e.to_string(),
        })?;

        let (tx, rx) = mpsc::sync_channel(options.queue_capacity);
        let interval = options.flush_interval;
        let thread = std::thread::Builder::new()
            .name("loadrig-recorder".into())
            .spawn(move || {
                normal_scheduling();
                sink.run(rx, interval)
            })
            .map_err(|source| RecordError::Thread { source })?;

        Ok(RecorderHandle {
            inner: Arc::new(Inner {
                tx,
                shared,
                thread: Mutex::new(Some(thread)),
                path,
                capacity: options.queue_capacity,
                start_time,
            }),
        })
    }
}

/// The station's end of a recorder: cheap to clone, `Send + Sync`.
///
/// [`record`](Self::record) and [`try_record`](Self::try_record) never
/// block; the others may wait for the writer thread and are not for the
/// control path. When the last clone is dropped without
/// [`finish`](Self::finish), the drop finishes the file (and waits for it).
#[derive(Debug, Clone)]
pub struct RecorderHandle {
    inner: Arc<Inner>,
}

impl RecorderHandle {
    /// Queues a record; never blocks. If the queue is full or the recorder
    /// has finished, the record is dropped and counted ([`dropped`](Self::dropped)).
    pub fn record(&self, record: impl Into<Record>) {
        let _ = self.try_record(record);
    }

    /// Like [`record`](Self::record), but says whether the record was queued.
    /// A refused record is counted as dropped either way.
    ///
    /// The last quarter of the queue is kept for the records a review
    /// cannot do without (events, operator commands, gain changes): a burst
    /// of telemetry fills at most three quarters, so that an e-stop or a
    /// fault event is not lost behind it.
    pub fn try_record(&self, record: impl Into<Record>) -> Result<(), RecordError> {
        let record = record.into();
        let essential = matches!(
            record.channel(),
            ChannelKind::Event | ChannelKind::Command | ChannelKind::Gains | ChannelKind::Test
        );
        let routine_room = self.inner.capacity - self.inner.capacity / 4;
        if !essential && self.inner.shared.queued.load(Ordering::Relaxed) >= routine_room.max(1) {
            self.inner.shared.count_drop();
            return Err(RecordError::QueueFull {
                capacity: self.inner.capacity,
            });
        }
        self.inner.shared.queued.fetch_add(1, Ordering::Relaxed);
        match self.inner.tx.try_send(Cmd::Record(record)) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(_)) => {
                self.inner.shared.queued.fetch_sub(1, Ordering::Relaxed);
                self.inner.shared.count_drop();
                Err(RecordError::QueueFull {
                    capacity: self.inner.capacity,
                })
            }
            Err(TrySendError::Disconnected(_)) => {
                self.inner.shared.queued.fetch_sub(1, Ordering::Relaxed);
                self.inner.shared.count_drop();
                Err(RecordError::Closed)
            }
        }
    }

    /// Queues a record, waiting for room in the queue: for producers that
    /// run faster than real time and must lose nothing (lockstep simulation,
    /// conversions). Never call it from the control path.
    pub fn record_blocking(&self, record: impl Into<Record>) -> Result<(), RecordError> {
        self.inner.shared.queued.fetch_add(1, Ordering::Relaxed);
        self.inner.tx.send(Cmd::Record(record.into())).map_err(|_| {
            self.inner.shared.queued.fetch_sub(1, Ordering::Relaxed);
            self.inner.shared.count_drop();
            RecordError::Closed
        })
    }

    /// Writes an MCAP Metadata record (e.g. the `device` handshake once the
    /// link is up: a later record of the same name supersedes the earlier
    /// one for [`Recording::metadata`](crate::Recording::metadata)). Waits
    /// for room in the queue; not for the control path.
    pub fn write_metadata(
        &self,
        name: impl Into<String>,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), RecordError> {
        let cmd = metadata_cmd(name.into(), metadata)?;
        self.inner.tx.send(cmd).map_err(|_| RecordError::Closed)
    }

    /// Like [`write_metadata`](Self::write_metadata), but never waits: for
    /// the control path. It may use the whole queue (as events do); when
    /// even that is full it is refused with [`RecordError::QueueFull`].
    pub fn try_write_metadata(
        &self,
        name: impl Into<String>,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), RecordError> {
        let cmd = metadata_cmd(name.into(), metadata)?;
        match self.inner.tx.try_send(cmd) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(_)) => Err(RecordError::QueueFull {
                capacity: self.inner.capacity,
            }),
            Err(TrySendError::Disconnected(_)) => Err(RecordError::Closed),
        }
    }

    /// Attach a file (a profile started, say) without waiting; refused
    /// when the queue is full, like [`RecorderHandle::try_write_metadata`].
    pub fn try_attach(&self, attachment: FileAttachment) -> Result<(), RecordError> {
        match self.inner.tx.try_send(Cmd::Attach(attachment)) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(_)) => Err(RecordError::QueueFull {
                capacity: self.inner.capacity,
            }),
            Err(TrySendError::Disconnected(_)) => Err(RecordError::Closed),
        }
    }

    /// Writes everything queued so far to the file now and waits until it
    /// is there (e.g. after an e-stop). Not for the control path.
    pub fn flush(&self) -> Result<(), RecordError> {
        let (ack_tx, ack_rx) = mpsc::sync_channel(1);
        self.inner
            .tx
            .send(Cmd::Flush(ack_tx))
            .map_err(|_| RecordError::Closed)?;
        match ack_rx.recv() {
            Ok(Ok(())) => Ok(()),
            Ok(Err(message)) => Err(RecordError::Write {
                path: self.inner.path.clone(),
                message,
            }),
            Err(_) => Err(RecordError::Closed),
        }
    }

    /// Writes what is still queued, the final `/recorder` stats and the
    /// `recorder` metadata record, the MCAP summary and footer; syncs the
    /// file and stops the writer thread. Records sent afterwards through
    /// other clones are dropped (and counted, but no longer written).
    pub fn finish(self) -> Result<RecordingSummary, RecordError> {
        let thread = self
            .inner
            .thread
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take();
        let Some(thread) = thread else {
            return Err(RecordError::Closed);
        };
        // If the thread already stopped, the send fails and join reports why.
        let _ = self.inner.tx.send(Cmd::Finish);
        thread.join().unwrap_or(Err(RecordError::WriterPanicked))
    }

    /// Records dropped so far.
    pub fn dropped(&self) -> u64 {
        self.inner.shared.dropped.load(Ordering::Relaxed)
    }

    /// Why writing stopped, if it failed (then every later record is dropped).
    pub fn error(&self) -> Option<&str> {
        self.inner.shared.failure.get().map(String::as_str)
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.inner.path
    }

    /// Session time zero (from the metadata).
    pub fn start_time(&self) -> SystemTime {
        self.inner.start_time
    }

    /// The queue's capacity, records.
    pub fn queue_capacity(&self) -> usize {
        self.inner.capacity
    }
}

#[derive(Debug)]
struct Inner {
    tx: SyncSender<Cmd>,
    shared: Arc<Shared>,
    thread: Mutex<Option<JoinHandle<Result<RecordingSummary, RecordError>>>>,
    path: PathBuf,
    capacity: usize,
    start_time: SystemTime,
}

impl Drop for Inner {
    /// The last handle went away without `finish`: finish the file anyway.
    fn drop(&mut self) {
        let thread = self
            .thread
            .get_mut()
            .unwrap_or_else(PoisonError::into_inner)
            .take();
        if let Some(thread) = thread {
            let _ = self.tx.send(Cmd::Finish);
            let _ = thread.join();
        }
    }
}

/// State shared by the handles and the writer thread.
#[derive(Debug, Default)]
struct Shared {
    dropped: AtomicU64,
    failure: OnceLock<String>,
    /// Records in the queue (sent, not yet taken by the writer).
    queued: AtomicUsize,
}

impl Shared {
    fn count_drop(&self) {
        self.dropped.fetch_add(1, Ordering::Relaxed);
    }
}

/// The records live, for a consumer beside the file (the Foxglove bridge):
/// while switched on, the writer thread hands each record on, once it has
/// written it, into a bounded channel without waiting; when the consumer
/// falls behind, records are dropped and counted. The producer (the control
/// thread) does nothing more for it.
#[derive(Debug, Clone)]
pub struct Mirror {
    tx: SyncSender<Record>,
    on: Arc<std::sync::atomic::AtomicBool>,
    dropped: Arc<std::sync::atomic::AtomicU64>,
}

impl PartialEq for Mirror {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.on, &other.on)
    }
}

impl Mirror {
    /// A mirror (off) and the receiving end of its `capacity` copies.
    pub fn new(capacity: usize) -> (Mirror, std::sync::mpsc::Receiver<Record>) {
        let (tx, rx) = mpsc::sync_channel(capacity.max(1));
        (
            Mirror {
                tx,
                on: Arc::default(),
                dropped: Arc::default(),
            },
            rx,
        )
    }

    /// Switch the copies on or off; while off, nothing is handed on.
    pub fn set_enabled(&self, on: bool) {
        self.on.store(on, Ordering::Relaxed);
    }

    /// Whether records are being handed on.
    pub fn is_enabled(&self) -> bool {
        self.on.load(Ordering::Relaxed)
    }

    /// Copies dropped because the consumer was behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    fn forward(&self, record: Record) {
        if self.on.load(Ordering::Relaxed)
            && let Err(TrySendError::Full(_)) = self.tx.try_send(record)
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// The MCAP log time of session time `t_s`: the session's start plus it.
/// The MCAP log time of session time `t_s` in a file started at `start_ns`.
pub(crate) fn log_time_ns(start_ns: u64, t_s: f64) -> u64 {
    // NaN -> 0 offset, huge values saturate: both are safe casts.
    let offset_ns = (t_s * 1e9).round() as i64;
    let start = i64::try_from(start_ns).unwrap_or(i64::MAX);
    u64::try_from(start.saturating_add(offset_ns)).unwrap_or(0)
}

/// What a new file begins with after its channels.
struct FileStart<'a> {
    start_time: SystemTime,
    metadata: &'a BTreeMap<String, BTreeMap<String, String>>,
    attachments: &'a [FileAttachment],
}

/// The media type of the TOML files attached.
pub const TOML_MEDIA_TYPE: &str = "application/toml";

/// A file to attach to the recording (an MCAP Attachment record).
#[derive(Debug, Clone, PartialEq)]
pub struct FileAttachment {
    /// File name, e.g. "rig.toml" or "profile staircase_0_10_0.toml".
    pub name: String,
    /// e.g. [`TOML_MEDIA_TYPE`], "text/csv".
    pub media_type: String,
    /// Session time it was attached at, s (its log time is the start plus this).
    pub t_s: f64,
    /// Its contents, written as they are.
    pub data: Vec<u8>,
}

impl FileAttachment {
    fn to_mcap(&self, start_ns: u64) -> mcap::Attachment<'_> {
        let log_time = log_time_ns(start_ns, self.t_s);
        mcap::Attachment {
            log_time,
            create_time: log_time,
            name: self.name.clone(),
            media_type: self.media_type.clone(),
            data: std::borrow::Cow::Borrowed(&self.data),
        }
    }
}

#[derive(Debug)]
enum Cmd {
    Record(Record),
    Metadata(Metadata),
    Attach(FileAttachment),
    Flush(SyncSender<Result<(), String>>),
    Finish,
}

/// The writer thread's side: owns the MCAP writer.
struct Sink {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    /// A second handle on the file, to sync it and read its size.
    file: File,
    sync_to_disk: bool,
    ids: [u16; CHANNEL_COUNT],
    sequences: [u32; CHANNEL_COUNT],
    counts: [u64; CHANNEL_COUNT],
    start_ns: u64,
    created: Instant,
    latest_t_s: f64,
    log_bounds: Option<(u64, u64)>,
    last_stats: Instant,
    file_bytes: u64,
    queue_capacity: usize,
    scratch: Vec<u8>,
    shared: Arc<Shared>,
    /// Something was written since the last flush.
    dirty: bool,
    /// Set once a write failed; everything after is dropped.
    failed: Option<String>,
    /// Where each record goes on after it is written (the live bridge).
    mirror: Option<Mirror>,
    /// The plotted signals' extremes, attached when the file is finished.
    overview: crate::Overview,
}

impl Sink {
    fn start(
        path: &Path,
        file: File,
        sync_handle: File,
        options: &RecorderOptions,
        begin: &FileStart<'_>,
        shared: Arc<Shared>,
    ) -> Result<Sink, Box<dyn std::error::Error + Send + Sync>> {
        let FileStart {
            start_time,
            metadata,
            attachments,
        } = *begin;
        let compression = match options.compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::None => None,
        };
        let write_options = mcap::WriteOptions::new()
            .library(concat!(
                env!("CARGO_PKG_NAME"),
                " ",
                env!("CARGO_PKG_VERSION")
            ))
            .compression(compression)
            .compression_level(options.compression_level)
            .chunk_size(Some(options.chunk_size))
            // Keep each chunk in memory until it is complete, then write it
            // whole: the file never holds a half-written chunk with a
            // placeholder header, only complete chunks (a crash mid-write
            // cuts at most the last one, which readers then skip).
            .disable_seeking(true)
            // Compress on this thread only: the control loop needs the other core.
            .compression_threads(0);
        let mut writer = write_options.create(BufWriter::with_capacity(FILE_BUFFER, file))?;

        let mut ids = [0u16; CHANNEL_COUNT];
        for &channel in ChannelKind::ALL {
            let schema = serde_json::to_vec(&channel.json_schema())?;
            let schema_id = writer.add_schema(channel.schema_name(), SCHEMA_ENCODING, &schema)?;
            ids[channel.index()] = writer.add_channel(
                schema_id,
                channel.topic(),
                MESSAGE_ENCODING,
                &BTreeMap::new(),
            )?;
        }
        for (name, map) in metadata {
            writer.write_metadata(&Metadata {
                name: name.clone(),
                metadata: map.clone(),
            })?;
        }
        let start_ns = crate::metadata::unix_ns(start_time);
        for a in attachments {
            writer.attach(&a.to_mcap(start_ns))?;
        }
        writer.flush()?;
        if options.sync_to_disk {
            sync_handle.sync_data()?;
        }
        let file_bytes = sync_handle.metadata()?.len();
        let now = Instant::now();
        Ok(Sink {
            path: path.to_path_buf(),
            writer,
            file: sync_handle,
            sync_to_disk: options.sync_to_disk,
            ids,
            sequences: [0; CHANNEL_COUNT],
            counts: [0; CHANNEL_COUNT],
            start_ns: crate::metadata::unix_ns(start_time),
            created: now,
            latest_t_s: 0.0,
            log_bounds: None,
            last_stats: now,
            file_bytes,
            queue_capacity: options.queue_capacity,
            scratch: Vec::with_capacity(1024),
            shared,
            dirty: false,
            failed: None,
            mirror: options.mirror.clone(),
            overview: crate::Overview::default(),
        })
    }

    /// The writer thread's loop: until `Finish` or the last handle is gone.
    fn run(
        mut self,
        rx: Receiver<Cmd>,
        interval: Duration,
    ) -> Result<RecordingSummary, RecordError> {
        let mut next_flush = Instant::now() + interval;
        loop {
            let now = Instant::now();
            if now >= next_flush {
                let result = self.flush();
                self.check(result);
                next_flush = now + interval;
            }
            let cmd = match rx.recv_timeout(next_flush.saturating_duration_since(now)) {
                Ok(cmd) => cmd,
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => break,
            };
            match cmd {
                Cmd::Record(record) => {
                    self.shared.queued.fetch_sub(1, Ordering::Relaxed);
                    if self.failed.is_some() {
                        self.shared.count_drop();
                    } else {
                        let result = self.write(&record);
                        self.check(result);
                    }
                    // Live consumers go on even when the file failed.
                    if let Some(m) = &self.mirror {
                        m.forward(record);
                    }
                }
                Cmd::Metadata(metadata) => {
                    if self.failed.is_none() {
                        self.dirty = true;
                        let result = self.writer.write_metadata(&metadata).map_err(Into::into);
                        self.check(result);
                    }
                }
                Cmd::Attach(a) => {
                    if self.failed.is_none() {
                        self.dirty = true;
                        let result = self
                            .writer
                            .attach(&a.to_mcap(self.start_ns))
                            .map_err(Into::into);
                        self.check(result);
                    }
                }
                Cmd::Flush(ack) => {
                    let result = match &self.failed {
                        Some(message) => Err(message.clone()),
                        None => {
                            let result = self.flush();
                            self.check(result);
                            self.failed.clone().map_or(Ok(()), Err)
                        }
                    };
                    let _ = ack.send(result);
                    next_flush = Instant::now() + interval;
                }
                Cmd::Finish => break,
            }
        }
        // Count what is still queued behind a Finish (sent by other clones).
        while let Ok(cmd) = rx.try_recv() {
            match cmd {
                Cmd::Record(record) if self.failed.is_none() => {
                    let result = self.write(&record);
                    self.check(result);
                }
                Cmd::Record(_) => self.shared.count_drop(),
                Cmd::Flush(ack) => {
                    let _ = ack.send(Err("the recorder finished".into()));
                }
                Cmd::Metadata(_) | Cmd::Attach(_) | Cmd::Finish => {}
            }
        }
        self.finish()
    }

    /// Notes the first failure; the handles see it through `error()`.
    fn check(&mut self, result: Result<(), WriteError>) {
        if let Err(e) = result
            && self.failed.is_none()
        {
            let message = e.to_string();
            let _ = self.shared.failure.set(message.clone());
            self.failed = Some(message);
        }
    }

    fn log_time(&self, t_s: f64) -> u64 {
        log_time_ns(self.start_ns, t_s)
    }

    fn write(&mut self, record: &Record) -> Result<(), WriteError> {
        self.scratch.clear();
        if record.write_json(&mut self.scratch).is_err() {
            // Plain structs of numbers and strings cannot fail to serialize;
            // should one ever, drop that record rather than the recording.
            self.shared.count_drop();
            return Ok(());
        }
        let t_s = record.t_s();
        if t_s > self.latest_t_s {
            self.latest_t_s = t_s;
        }
        let log_time = self.log_time(t_s);
        self.write_message(record.channel(), log_time)?;
        self.overview.add(record);
        if let Record::Event(event) = record {
            self.scratch.clear();
            serde_json::to_writer(&mut self.scratch, &LogMessage::of_event(event, log_time))?;
            self.write_message(ChannelKind::Log, log_time)?;
        }
        Ok(())
    }

    /// Writes `self.scratch` as the next message of `channel`.
    fn write_message(&mut self, channel: ChannelKind, log_time: u64) -> Result<(), WriteError> {
        let i = channel.index();
        let header = MessageHeader {
            channel_id: self.ids[i],
            sequence: self.sequences[i],
            log_time,
            publish_time: log_time,
        };
        self.writer.write_to_known_channel(&header, &self.scratch)?;
        self.sequences[i] = self.sequences[i].wrapping_add(1);
        self.counts[i] += 1;
        self.log_bounds = Some(match self.log_bounds {
            None => (log_time, log_time),
            Some((a, b)) => (a.min(log_time), b.max(log_time)),
        });
        self.dirty = true;
        Ok(())
    }

    fn write_stats(&mut self, is_final: bool) -> Result<(), WriteError> {
        let recorder = ChannelKind::Recorder.index();
        let stats = RecorderStats {
            t_s: self.latest_t_s,
            wall_elapsed_s: self.created.elapsed().as_secs_f64(),
            messages_written: self
                .counts
                .iter()
                .enumerate()
                .filter(|&(i, _)| i != recorder)
                .map(|(_, n)| n)
                .sum(),
            dropped_records: self.shared.dropped.load(Ordering::Relaxed),
            queue_capacity: self.queue_capacity as u64,
            file_bytes: self.file_bytes,
            is_final,
        };
        self.scratch.clear();
        serde_json::to_writer(&mut self.scratch, &stats)?;
        let log_time = self.log_time(self.latest_t_s);
        self.last_stats = Instant::now();
        self.write_message(ChannelKind::Recorder, log_time)
    }

    /// Ends the chunk and puts it in the file (and on the disk).
    fn flush(&mut self) -> Result<(), WriteError> {
        if self.last_stats.elapsed() >= STATS_PERIOD {
            self.write_stats(false)?;
        }
        if !self.dirty {
            return Ok(());
        }
        self.dirty = false;
        self.writer.flush()?;
        if self.sync_to_disk {
            self.file.sync_data()?;
        }
        self.file_bytes = self.file.metadata()?.len();
        Ok(())
    }

    fn finish(mut self) -> Result<RecordingSummary, RecordError> {
        let path = self.path.clone();
        if let Some(message) = self.failed.take() {
            return Err(RecordError::Write { path, message });
        }
        self.write_summary().map_err(|e| RecordError::Write {
            path,
            message: e.to_string(),
        })
    }

    fn write_summary(mut self) -> Result<RecordingSummary, WriteError> {
        self.write_stats(true)?;
        let messages_per_topic: BTreeMap<String, u64> = ChannelKind::ALL
            .iter()
            .map(|c| (c.topic().to_string(), self.counts[c.index()]))
            .collect();
        let messages_written: u64 = self.counts.iter().sum();
        let dropped_records = self.shared.dropped.load(Ordering::Relaxed);
        let duration = self
            .log_bounds
            .map(|(a, b)| Duration::from_nanos(b - a))
            .unwrap_or_default();

        let mut recorder = BTreeMap::new();
        recorder.insert("messages_written".into(), messages_written.to_string());
        for (topic, n) in &messages_per_topic {
            recorder.insert(format!("messages.{topic}"), n.to_string());
        }
        recorder.insert("dropped_records".into(), dropped_records.to_string());
        recorder.insert("duration_s".into(), duration.as_secs_f64().to_string());
        recorder.insert(
            "wall_time_s".into(),
            self.created.elapsed().as_secs_f64().to_string(),
        );
        recorder.insert("finished_at_utc".into(), rfc3339_utc(SystemTime::now()));
        self.writer.write_metadata(&Metadata {
            name: names::RECORDER.into(),
            metadata: recorder,
        })?;
        let overview = FileAttachment {
            name: crate::overview::OVERVIEW_ATTACHMENT.into(),
            media_type: crate::overview::OVERVIEW_MEDIA_TYPE.into(),
            t_s: self.latest_t_s,
            data: self.overview.to_json(),
        };
        self.writer.attach(&overview.to_mcap(self.start_ns))?;

        self.writer.finish()?;
        let buffered = self.writer.into_inner();
        let file = buffered.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        let file_size_bytes = file.metadata()?.len();
        Ok(RecordingSummary {
            path: self.path,
            messages_per_topic,
            messages_written,
            dropped_records,
            file_size_bytes,
            duration,
            wall_time: self.created.elapsed(),
        })
    }
}

/// The writer thread's internal error type: formatted into `RecordError` at the edge.
type WriteError = Box<dyn std::error::Error + Send + Sync>;

/// A metadata record for the writer; the recorder's own name is reserved.
fn metadata_cmd(name: String, metadata: BTreeMap<String, String>) -> Result<Cmd, RecordError> {
    if name == names::RECORDER {
        return Err(RecordError::ReservedMetadataName { name });
    }
    Ok(Cmd::Metadata(Metadata { name, metadata }))
}

/// Put the calling thread on normal scheduling at nice 0. A thread inherits
/// its creator's policy: a recorder created from the station's real-time
/// control thread (a new file at a mode change) would otherwise compress
/// and fsync at `SCHED_FIFO`, ahead of everything else on a two-core
/// machine. Lowering a thread's priority needs no privilege.
#[allow(unsafe_code)]
pub fn normal_scheduling() {
    #[cfg(target_os = "linux")]
    {
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: plain system calls on the calling thread (id 0 / gettid)
        // with a valid pointer to a local parameter block.
        unsafe {
            libc::sched_setscheduler(0, libc::SCHED_OTHER, &param);
            let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
            libc::setpriority(libc::PRIO_PROCESS, tid, 0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Event, OperatorCommand, TelemetrySample};

    /// A handle whose queue nobody drains (the writer stalled, as behind a
    /// slow disk), holding `capacity` records.
    fn stalled(capacity: usize) -> (RecorderHandle, Receiver<Cmd>) {
        let (tx, rx) = mpsc::sync_channel(capacity);
        let handle = RecorderHandle {
            inner: Arc::new(Inner {
                tx,
                shared: Arc::new(Shared::default()),
                thread: Mutex::new(None),
                path: PathBuf::from("stalled.mcap"),
                capacity,
                start_time: SystemTime::UNIX_EPOCH,
            }),
        };
        (handle, rx)
    }

    #[test]
    fn telemetry_cannot_crowd_events_and_commands_out_of_the_queue() {
        let (h, _rx) = stalled(8);
        let mut taken = 0;
        for _ in 0..100 {
            if h.try_record(TelemetrySample::default()).is_ok() {
                taken += 1;
            }
        }
        assert_eq!(taken, 6, "telemetry fills three quarters of the queue");
        assert_eq!(h.dropped(), 94);
        assert!(
            h.try_record(Event::default()).is_ok(),
            "an event still fits"
        );
        assert!(h.try_record(OperatorCommand::default()).is_ok());
        assert!(
            matches!(
                h.try_record(Event::default()),
                Err(RecordError::QueueFull { capacity: 8 })
            ),
            "and when the whole queue is full, even an event is refused (counted)"
        );
        assert_eq!(h.dropped(), 95);
        // Metadata from the control path never waits for room.
        assert!(matches!(
            h.try_write_metadata("device", BTreeMap::new()),
            Err(RecordError::QueueFull { capacity: 8 })
        ));
    }
}
