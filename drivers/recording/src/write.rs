//! Writing sdevo recordings: rosbag2-compatible MCAP (ROS 2 CDR) that ROS 2 tools and Foxglove
//! open, self-contained (camera metadata and calibration inside), and crash-safe.
//!
//! Layout: one `event_camera_msgs/msg/EventPacket` topic per camera (`/left/events`,
//! `/right/events`; `evt3` payloads for Prophesee-class and simulated cameras, `libcaer` for
//! iniVation ones), `/pose` and `/ground_truth` as `geometry_msgs/msg/PoseStamped` stamped with
//! left-camera sensor time, a metadata record `sdevo` (cameras, clock) and one `calibration`.
//!
//! Crash safety: the file is written as `NAME.partial` and renamed to `NAME` only by
//! [`Recorder::finish`]. The current chunk is closed and flushed to the OS every
//! `flush_every_us` of sensor time, so a process that dies (or a cable pulled mid-run) leaves
//! every earlier chunk readable; [`crate::read`] recovers them from a cut-off file.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use events::{CameraId, CameraInfo, EventBatch, SourceInfo, StampedPose, Vendor};
use formats::Encoding;
use formats::evt3::Evt3Encoder;
use mcap::{Compression, WriteOptions, Writer};

use crate::ros2::{
    EVENT_PACKET, EventPacket, POSE_STAMPED, PoseStampedMsg, event_packet_schema,
    pose_stamped_schema,
};

/// Chunk compression.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum ChunkCompression {
    /// Uncompressed chunks: the default. EVT 3.0 payloads shrink only ~11 % with LZ4 while
    /// writing gets ~20 % slower (BENCHMARKS.md), and a live rig cannot wait for the disk.
    None,
    /// LZ4 frames.
    Lz4,
    /// Zstandard (smaller, slower).
    Zstd,
}

impl ChunkCompression {
    /// Parses `none`, `lz4` or `zstd`.
    pub fn parse(s: &str) -> Option<ChunkCompression> {
        match s {
            "none" => Some(ChunkCompression::None),
            "lz4" => Some(ChunkCompression::Lz4),
            "zstd" => Some(ChunkCompression::Zstd),
            _ => None,
        }
    }
}

/// Recorder settings.
#[derive(Copy, Clone, Debug)]
pub struct RecorderConfig {
    /// Chunk compression.
    pub compression: ChunkCompression,
    /// Uncompressed bytes per chunk before it is closed.
    pub chunk_size: u64,
    /// Close the chunk and flush to the OS at least this often, in µs of sensor time.
    pub flush_every_us: i64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        RecorderConfig {
            compression: ChunkCompression::None,
            chunk_size: 1 << 20,
            flush_every_us: 1_000_000,
        }
    }
}

/// Why recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// Creating, writing or renaming the file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("{path}: writing MCAP: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What the writer said.
        source: mcap::McapError,
    },
    /// The source has a camera this recorder cannot encode.
    #[error("camera {0}: {1}")]
    Camera(CameraId, String),
}

/// Topic of a camera's events in our recordings.
pub fn event_topic(id: CameraId) -> String {
    format!("/{}/events", id.name())
}
/// Topic of estimated poses.
pub const POSE_TOPIC: &str = "/pose";
/// Topic of ground-truth poses.
pub const GROUND_TRUTH_TOPIC: &str = "/ground_truth";

struct Track {
    channel: u16,
    encoding: Encoding,
    evt3: Evt3Encoder,
    seq: u64,
    info: CameraInfo,
    events: u64,
    messages: u64,
}

/// What a finished recording holds.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecordSummary {
    /// The final file.
    pub path: PathBuf,
    /// CD events per camera (index by [`CameraId::index`]).
    pub events: [u64; 2],
    /// Messages in the file.
    pub messages: u64,
    /// Events whose time went backwards and were written at their predecessor's time.
    pub clamped: u64,
}

/// Writes one recording. Drop without [`Recorder::finish`] leaves a valid but `.partial` file.
pub struct Recorder {
    writer: Option<Writer<BufWriter<File>>>,
    path: PathBuf,
    partial: PathBuf,
    tracks: [Option<Track>; 2],
    pose_channel: u16,
    gt_channel: u16,
    config: RecorderConfig,
    payload: Vec<u8>,
    message: Vec<u8>,
    last_flush_us: Option<i64>,
    poses: u64,
    ground_truth: u64,
}

fn compression(c: ChunkCompression) -> Option<Compression> {
    match c {
        ChunkCompression::None => None,
        ChunkCompression::Lz4 => Some(Compression::Lz4),
        ChunkCompression::Zstd => Some(Compression::Zstd),
    }
}

/// The rosbag2 QoS profile string for a topic (reliable, keep last 1000), as rosbag2 stores it.
const QOS: &str = "- history: keep_last\n  depth: 1000\n  reliability: reliable\n  durability: volatile\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: automatic\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false";

impl Recorder {
    /// Creates `path` (as `path.partial` until finished) for the cameras of `info`, storing its
    /// metadata, calibration and ground truth.
    pub fn create(
        path: &Path,
        info: &SourceInfo,
        config: RecorderConfig,
    ) -> Result<Recorder, RecordError> {
        let mut partial = path.as_os_str().to_owned();
        partial.push(".partial");
        let partial = PathBuf::from(partial);
        let io = |source| RecordError::Io {
            path: partial.clone(),
            source,
        };
        let file = File::create(&partial).map_err(io)?;
        let mc = |source| RecordError::Mcap {
            path: partial.clone(),
            source,
        };
        let mut writer = WriteOptions::new()
            .profile("ros2")
            .library(concat!("sdevo ", env!("CARGO_PKG_VERSION")))
            .compression(compression(config.compression))
            .chunk_size(Some(config.chunk_size))
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(mc)?;
        let qos = BTreeMap::from([("offered_qos_profiles".to_string(), QOS.to_string())]);
        let ev_schema = writer
            .add_schema(EVENT_PACKET, "ros2msg", event_packet_schema().as_bytes())
            .map_err(mc)?;
        let pose_schema = writer
            .add_schema(POSE_STAMPED, "ros2msg", pose_stamped_schema().as_bytes())
            .map_err(mc)?;
        let mut tracks: [Option<Track>; 2] = [None, None];
        let mut meta = BTreeMap::new();
        meta.insert("format_version".to_string(), "1".to_string());
        meta.insert("shared_clock".to_string(), info.shared_clock.to_string());
        meta.insert("source".to_string(), info.name.clone());
        for cam in &info.cameras {
            let encoding = match cam.vendor {
                Vendor::Inivation => Encoding::Libcaer,
                _ => Encoding::Evt3,
            };
            if encoding == Encoding::Evt3 && (cam.width > 2048 || cam.height > 2048) {
                return Err(RecordError::Camera(
                    cam.id,
                    format!("{}x{} exceeds EVT 3.0's 2048x2048", cam.width, cam.height),
                ));
            }
            let topic = event_topic(cam.id);
            let channel = writer
                .add_channel(ev_schema, &topic, "cdr", &qos)
                .map_err(mc)?;
            let p = format!("camera.{}.", cam.id.name());
            for (k, v) in [
                ("topic", topic.clone()),
                ("vendor", cam.vendor.name().to_string()),
                ("model", cam.model.clone()),
                ("serial", cam.serial.clone()),
                ("width", cam.width.to_string()),
                ("height", cam.height.to_string()),
                ("sync_role", cam.sync_role.name().to_string()),
                ("encoding", encoding.name().to_string()),
                ("origin", cam.origin.clone()),
            ] {
                meta.insert(format!("{p}{k}"), v);
            }
            tracks[cam.id.index()] = Some(Track {
                channel,
                encoding,
                evt3: Evt3Encoder::new(),
                seq: 0,
                info: cam.clone(),
                events: 0,
                messages: 0,
            });
        }
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "sdevo".to_string(),
                metadata: meta,
            })
            .map_err(mc)?;
        if let Some(cal) = &info.calibration {
            let metadata = BTreeMap::from([
                ("format".to_string(), cal.format.clone()),
                ("text".to_string(), cal.text.clone()),
            ]);
            writer
                .write_metadata(&mcap::records::Metadata {
                    name: "calibration".to_string(),
                    metadata,
                })
                .map_err(mc)?;
        }
        let pose_channel = writer
            .add_channel(pose_schema, POSE_TOPIC, "cdr", &qos)
            .map_err(mc)?;
        let gt_channel = writer
            .add_channel(pose_schema, GROUND_TRUTH_TOPIC, "cdr", &qos)
            .map_err(mc)?;
        let mut rec = Recorder {
            writer: Some(writer),
            path: path.to_path_buf(),
            partial,
            tracks,
            pose_channel,
            gt_channel,
            config,
            payload: Vec::with_capacity(1 << 17),
            message: Vec::with_capacity(1 << 17),
            last_flush_us: None,
            poses: 0,
            ground_truth: 0,
        };
        for p in &info.ground_truth {
            rec.write_ground_truth(p)?;
        }
        rec.flush()?;
        Ok(rec)
    }

    fn writer(&mut self) -> &mut Writer<BufWriter<File>> {
        // Invariant: `writer` is `Some` until `finish`/`drop` take it, and both consume `self`.
        self.writer.as_mut().expect("recorder used after finish")
    }

    fn mcap_err(&self, source: mcap::McapError) -> RecordError {
        RecordError::Mcap {
            path: self.partial.clone(),
            source,
        }
    }

    fn write_raw(&mut self, channel: u16, sequence: u32, log_time: u64) -> Result<(), RecordError> {
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence,
            log_time,
            publish_time: log_time,
        };
        let data = std::mem::take(&mut self.message);
        let r = self.writer().write_to_known_channel(&header, &data);
        self.message = data;
        r.map_err(|e| self.mcap_err(e))
    }

    /// Appends one batch of a camera as one `EventPacket` message (triggers go into the same
    /// EVT 3.0 stream). Empty batches still advance the stream time.
    pub fn write_batch(&mut self, batch: &EventBatch) -> Result<(), RecordError> {
        let Some(track) = self.tracks[batch.camera.index()].as_mut() else {
            return Err(RecordError::Camera(
                batch.camera,
                "the recording was not created with this camera".into(),
            ));
        };
        self.payload.clear();
        let time_base = match track.encoding {
            Encoding::Libcaer => formats::libcaer::encode_packet(&batch.events, &mut self.payload),
            _ => {
                // Interleave triggers with events by time so the EVT 3.0 clock never steps back.
                let (mut e, mut t) = (0, 0);
                while e < batch.events.len() || t < batch.triggers.len() {
                    let next_trigger = batch.triggers.get(t).map(|x| x.t).unwrap_or(i64::MAX);
                    let run = batch.events[e..].partition_point(|ev| ev.t <= next_trigger);
                    if run > 0 {
                        track
                            .evt3
                            .encode(&batch.events[e..e + run], &mut self.payload);
                        e += run;
                    } else if let Some(tr) = batch.triggers.get(t) {
                        track.evt3.encode_trigger(tr, &mut self.payload);
                        t += 1;
                    }
                }
                if batch.watermark.0 > i64::MIN {
                    track.evt3.advance_to(batch.watermark.0, &mut self.payload);
                }
                track.evt3.time_base_ns()
            }
        };
        if self.payload.is_empty() {
            return Ok(());
        }
        let sensor_ns = batch.watermark.0.max(0) as u64 * 1000;
        let stamp = if batch.host_time.0 != 0 {
            batch.host_time
        } else {
            events::HostTime(sensor_ns)
        };
        let packet = EventPacket {
            stamp,
            frame_id: batch.camera.name(),
            height: track.info.height as u32,
            width: track.info.width as u32,
            seq: track.seq,
            time_base,
            encoding: track.encoding.name(),
            is_bigendian: false,
            events: &self.payload,
        };
        packet.to_cdr(&mut self.message);
        track.seq += 1;
        track.events += batch.events.len() as u64;
        track.messages += 1;
        let channel = track.channel;
        let seq = track.seq as u32;
        self.write_raw(channel, seq, stamp.0)?;
        let due = self
            .last_flush_us
            .is_none_or(|t| batch.watermark.0 - t >= self.config.flush_every_us);
        if due && batch.watermark.0 > i64::MIN {
            self.last_flush_us = Some(batch.watermark.0);
            self.flush()?;
        }
        Ok(())
    }

    fn write_pose_on(
        &mut self,
        channel: u16,
        seq: u64,
        p: &StampedPose,
    ) -> Result<(), RecordError> {
        PoseStampedMsg {
            t_us: p.t.0,
            frame_id: "world".to_string(),
            pose: p.pose,
        }
        .to_cdr(&mut self.message);
        self.write_raw(channel, seq as u32, p.t.0.max(0) as u64 * 1000)
    }

    /// Appends an estimated `world_from_cam_left` pose on `/pose`.
    pub fn write_pose(&mut self, p: &StampedPose) -> Result<(), RecordError> {
        self.poses += 1;
        self.write_pose_on(self.pose_channel, self.poses, p)
    }

    /// Appends a ground-truth pose on `/ground_truth`.
    pub fn write_ground_truth(&mut self, p: &StampedPose) -> Result<(), RecordError> {
        self.ground_truth += 1;
        self.write_pose_on(self.gt_channel, self.ground_truth, p)
    }

    /// Closes the current chunk and hands everything to the OS.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.writer().flush().map_err(|e| self.mcap_err(e))
    }

    fn close(&mut self) -> Result<(), RecordError> {
        let Some(mut w) = self.writer.take() else {
            return Ok(());
        };
        let mut files = String::new();
        for t in self.tracks.iter().flatten() {
            files.push_str(&format!("    - topic_metadata:\n        name: {}\n        type: {EVENT_PACKET}\n        serialization_format: cdr\n      message_count: {}\n", event_topic(t.info.id), t.messages));
        }
        let yaml = format!(
            "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  topics_with_message_count:\n{files}  compression_format: \"\"\n  compression_mode: \"\"\n"
        );
        let metadata = BTreeMap::from([("serialized_metadata".to_string(), yaml)]);
        let r = w.write_metadata(&mcap::records::Metadata {
            name: "rosbag2".to_string(),
            metadata,
        });
        let r = r.and_then(|_| w.finish().map(|_| ()));
        r.map_err(|source| RecordError::Mcap {
            path: self.partial.clone(),
            source,
        })?;
        let inner = w.into_inner();
        let file = inner.into_inner().map_err(|e| RecordError::Io {
            path: self.partial.clone(),
            source: e.into_error(),
        })?;
        file.sync_all().map_err(|source| RecordError::Io {
            path: self.partial.clone(),
            source,
        })
    }

    /// Writes the summary, syncs the file and renames it to its final name.
    pub fn finish(mut self) -> Result<RecordSummary, RecordError> {
        self.close()?;
        std::fs::rename(&self.partial, &self.path).map_err(|source| RecordError::Io {
            path: self.path.clone(),
            source,
        })?;
        let mut events = [0u64; 2];
        let mut messages = self.poses + self.ground_truth;
        let mut clamped = 0;
        for t in self.tracks.iter().flatten() {
            events[t.info.id.index()] = t.events;
            messages += t.messages;
            clamped += t.evt3.clamped();
        }
        Ok(RecordSummary {
            path: self.path.clone(),
            events,
            messages,
            clamped,
        })
    }

    /// Ends the recording after a failure: the file gets its summary (so every tool reads it)
    /// but keeps its `.partial` name, and that path is returned.
    pub fn abandon(mut self) -> PathBuf {
        let _ = self.close();
        self.partial.clone()
    }

    /// The path being written (`….partial` until finished).
    pub fn partial_path(&self) -> &Path {
        &self.partial
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        // Not finished: leave a readable file under its `.partial` name.
        let _ = self.close();
    }
}
