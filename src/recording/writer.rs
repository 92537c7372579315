//! The recorder thread: entries in, Foxglove messages out to the MCAP file and the live view.
//!
//! One foxglove [`Context`] carries every channel; the MCAP writer and the WebSocket server
//! are both sinks of it, so the live view shows exactly what the file holds. Log times are
//! the runtime's clock in nanoseconds since its zero ([`crate::time::Clock::zero`]).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Instant;

use anyhow::{Context as _, Result};
use crossbeam_channel::{Receiver, Sender, TrySendError};
use foxglove::messages::{
    packed_element_field::NumericType, points_annotation, CircleAnnotation, Color, CompressedImage,
    FrameTransform, FrameTransforms, ImageAnnotations, Log, PackedElementField, Point2, PointCloud,
    PointsAnnotation, Quaternion, RawImage, Timestamp, Vector3,
};
use foxglove::{Channel, ChannelBuilder, Context, McapWriterHandle, RawChannel, Schema};
use nalgebra::{Rotation3, UnitQuaternion};
use serde::Serialize;

use crate::camera::Frame;
use crate::flight::{SentSetpoint, Telemetry};
use crate::gimbal::GimbalFeedback;
use crate::tick::failsafe::FailsafeEvent;
use crate::time::stamp;

use super::config::{RecordingConfig, TopicRates};
use super::tick::TickRecord;
use super::topic;

/// What the executors hand the recorder.
pub enum Entry {
    Tick(Box<TickRecord>),
    /// A frame the core stepped on, with its arrival time.
    Frame(Arc<Frame>, Instant),
    /// A GazeLNN output: when it was published, the arrival of its frame, its scanpath
    /// (colour pixels) and its heatmap.
    Attention {
        at: Instant,
        frame_at: Instant,
        fixations: Vec<[f32; 2]>,
        heatmap: Vec<f32>,
    },
    /// Occupied cells (x forward, y right, metres) of the grid a policy step observed.
    Occupancy {
        at: Instant,
        points: Vec<[f32; 2]>,
    },
    Setpoint(SentSetpoint),
    Failsafe(Instant, FailsafeEvent),
}

/// What replay needs besides the messages, written as the ticks channel's metadata.
#[derive(Debug, Clone)]
pub struct RecordingMeta {
    /// The runtime's config, as JSON.
    pub config_json: String,
    /// The camera model the core used (JSON), when the source had its own.
    pub camera_model_json: Option<String>,
    /// The clock's zero: log times count from it.
    pub zero: Instant,
    /// When the core was created.
    pub started: Instant,
    pub heatmap_size: (u32, u32),
}

/// A handle the executors send through; cloning it is cheap. Never blocks.
///
/// One queue, so the file holds the entries in the order they were sent (a tick after the
/// frames it names, even in a file cut off mid-write); frames are large, so at most
/// `FRAME_BACKLOG` of them wait in it at once.
#[derive(Clone)]
pub struct Recorder {
    queue: Sender<Entry>,
    frames_queued: Arc<AtomicUsize>,
    dropped: Arc<AtomicU64>,
}

impl Recorder {
    /// Queues `entry`; when the recorder is behind, drops it and counts it.
    pub fn send(&self, entry: Entry) {
        let frame = matches!(entry, Entry::Frame(..));
        if frame && self.frames_queued.fetch_add(1, Ordering::AcqRel) >= FRAME_BACKLOG {
            self.frames_queued.fetch_sub(1, Ordering::AcqRel);
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return;
        }
        if let Err(TrySendError::Full(_)) = self.queue.try_send(entry) {
            if frame {
                self.frames_queued.fetch_sub(1, Ordering::AcqRel);
            }
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// What a recording holds, reported when it closes.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RecordingSummary {
    pub path: Option<PathBuf>,
    /// Messages written on each topic.
    pub messages: BTreeMap<String, u64>,
    /// Entries the executors could not queue (the recorder was behind).
    pub dropped: u64,
    pub bytes: u64,
    /// From the first message to the last, on the runtime's clock.
    pub duration_s: f64,
    pub mb_per_minute: f64,
    /// The live view's port, when it was on.
    pub live_port: Option<u16>,
}

/// The recorder thread; [`finish`](Self::finish) once every [`Recorder`] clone is dropped.
pub struct RecorderThread {
    handle: JoinHandle<Result<RecordingSummary>>,
    live_port: Option<u16>,
}

impl RecorderThread {
    /// Opens the file and the live view and starts the thread.
    pub fn start(config: &RecordingConfig, meta: RecordingMeta) -> Result<(Recorder, Self)> {
        let context = Context::new();
        let path = match &config.path {
            Some(path) if config.overwrite => Some(path.clone()),
            Some(path) => Some(free_path(path)),
            None => None,
        };
        let mcap = match &path {
            Some(path) => {
                if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir)
                        .with_context(|| format!("cannot create {}", dir.display()))?;
                }
                let file = if config.overwrite {
                    File::create(path)
                } else {
                    File::create_new(path)
                }
                .with_context(|| format!("cannot create the recording {}", path.display()))?;
                Some(context.mcap_writer().create(BufWriter::new(file))?)
            }
            None => None,
        };
        let live = (config.foxglove.address())
            .map(|address| {
                context
                    .websocket_server()
                    .name("gazepilot")
                    .bind(address.ip().to_string(), address.port())
                    .start_blocking()
                    .with_context(|| format!("cannot serve the live view on {address}"))
            })
            .transpose()?;
        let live_port = live.as_ref().map(|server| server.port());
        if let Some(port) = live_port {
            tracing::info!(port, "Foxglove live view: ws://<this host>:{port}");
        }
        let channels = Channels::new(&context, &meta)?;
        if let Some(mcap) = &mcap {
            let mut info = BTreeMap::new();
            info.insert("config".to_string(), meta.config_json.clone());
            info.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
            mcap.write_metadata("gazepilot", info)?;
        }
        let (queue, entries) = crossbeam_channel::bounded(BACKLOG);
        let frames_queued = Arc::new(AtomicUsize::new(0));
        let dropped = Arc::new(AtomicU64::new(0));
        let mut writer = Writer {
            frames_queued: frames_queued.clone(),
            _context: context,
            channels,
            gates: Gates::new(&config.rates),
            meta,
            counts: BTreeMap::new(),
            first_ns: None,
            last_ns: 0,
            png: Vec::new(),
        };
        let dropped_total = dropped.clone();
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                writer.run(&entries);
                writer.close(mcap, live, path, dropped_total.load(Ordering::Relaxed))
            })
            .context("cannot start the recorder thread")?;
        let recorder = Recorder {
            queue,
            frames_queued,
            dropped,
        };
        Ok((recorder, Self { handle, live_port }))
    }

    pub fn live_port(&self) -> Option<u16> {
        self.live_port
    }

    /// Waits for the queued entries to be written and closes the file.
    pub fn finish(self) -> Result<RecordingSummary> {
        let mut summary = self
            .handle
            .join()
            .map_err(|_| anyhow::anyhow!("the recorder thread panicked"))??;
        summary.live_port = self.live_port;
        Ok(summary)
    }
}

/// `path`, or the first free `STEM-N.EXT` beside it: a flight never overwrites an earlier one.
fn free_path(path: &Path) -> PathBuf {
    if !path.exists() {
        return path.to_path_buf();
    }
    let stem = path
        .file_stem()
        .map_or("recording".into(), |s| s.to_string_lossy());
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()));
    (1u32..)
        .map(|n| path.with_file_name(format!("{stem}-{n}{}", ext.as_deref().unwrap_or(""))))
        .find(|candidate| !candidate.exists())
        .expect("a free name")
}

/// Frames are large: at most this many wait, which bounds the memory a stalled disk can take.
const FRAME_BACKLOG: usize = 16;
/// Entries of every kind waiting: most of a minute of flight at the default rates.
const BACKLOG: usize = 4096;

/// Admits a topic's messages at most `hz` times a second of runtime time (0: all).
struct Gate {
    period_ns: u64,
    next_ns: u64,
}

impl Gate {
    fn new(hz: f64) -> Self {
        let period_ns = if hz > 0.0 { (1e9 / hz) as u64 } else { 0 };
        Self {
            period_ns,
            next_ns: 0,
        }
    }

    fn admit(&mut self, t_ns: u64) -> bool {
        // Every message: also one older than the last, as a frame GazeLNN ran on arrives after
        // the newer frame a policy step already used (replay needs both).
        if self.period_ns == 0 {
            return true;
        }
        if t_ns < self.next_ns {
            return false;
        }
        // On the grid of periods where the messages keep up, so the rate does not drift low.
        let on_grid = self.next_ns.saturating_add(self.period_ns);
        self.next_ns = if on_grid > t_ns {
            on_grid
        } else {
            t_ns.saturating_add(self.period_ns)
        };
        true
    }
}

struct Gates {
    frames: Gate,
    attention: Gate,
    occupancy: Gate,
    transforms: Gate,
    telemetry: Gate,
    gimbal_feedback: Gate,
}

impl Gates {
    fn new(rates: &TopicRates) -> Self {
        Self {
            frames: Gate::new(rates.frames_hz),
            attention: Gate::new(rates.attention_hz),
            occupancy: Gate::new(rates.occupancy_hz),
            transforms: Gate::new(rates.transforms_hz),
            telemetry: Gate::new(rates.telemetry_hz),
            gimbal_feedback: Gate::new(rates.gimbal_feedback_hz),
        }
    }
}

struct Channels {
    colour: Channel<CompressedImage>,
    depth: Channel<RawImage>,
    heatmap: Channel<RawImage>,
    scanpath: Channel<ImageAnnotations>,
    occupancy: Channel<PointCloud>,
    transforms: Channel<FrameTransforms>,
    failsafe: Channel<Log>,
    setpoints: Arc<RawChannel>,
    telemetry: Arc<RawChannel>,
    gimbal_goal: Arc<RawChannel>,
    gimbal_feedback: Arc<RawChannel>,
    ticks: Arc<RawChannel>,
}

impl Channels {
    fn new(context: &Arc<Context>, meta: &RecordingMeta) -> Result<Self> {
        let typed = |name: &str| ChannelBuilder::new(name).context(context);
        let json = |name: &str, schema: &str| {
            ChannelBuilder::new(name)
                .context(context)
                .message_encoding("json")
                .schema(Schema::new(
                    schema,
                    "jsonschema",
                    format!(r#"{{"title":"{schema}","type":"object"}}"#).into_bytes(),
                ))
        };
        let started_ns = meta.started.saturating_duration_since(meta.zero).as_nanos();
        let mut ticks = json(topic::TICKS, "gazepilot.TickRecord")
            .add_metadata("config", &meta.config_json)
            .add_metadata("started_ns", &started_ns.to_string())
            .add_metadata("heatmap_width", &meta.heatmap_size.0.to_string())
            .add_metadata("heatmap_height", &meta.heatmap_size.1.to_string());
        if let Some(model) = &meta.camera_model_json {
            ticks = ticks.add_metadata("camera_model", model);
        }
        Ok(Self {
            colour: typed(topic::COLOUR).build(),
            depth: typed(topic::DEPTH).build(),
            heatmap: typed(topic::HEATMAP).build(),
            scanpath: typed(topic::SCANPATH).build(),
            occupancy: typed(topic::OCCUPANCY).build(),
            transforms: typed(topic::TRANSFORMS).build(),
            failsafe: typed(topic::FAILSAFE).build(),
            setpoints: json(topic::SETPOINTS, "gazepilot.Setpoint").build_raw()?,
            telemetry: json(topic::TELEMETRY, "gazepilot.Telemetry").build_raw()?,
            gimbal_goal: json(topic::GIMBAL_GOAL, "gazepilot.GimbalGoal").build_raw()?,
            gimbal_feedback: json(topic::GIMBAL_FEEDBACK, "gazepilot.GimbalFeedback")
                .build_raw()?,
            ticks: ticks.build_raw()?,
        })
    }
}

struct Writer {
    frames_queued: Arc<AtomicUsize>,
    /// The sinks hold it weakly: it lives as long as the writer.
    _context: Arc<Context>,
    channels: Channels,
    gates: Gates,
    meta: RecordingMeta,
    counts: BTreeMap<String, u64>,
    first_ns: Option<u64>,
    last_ns: u64,
    png: Vec<u8>,
}

/// A setpoint as recorded.
#[derive(Serialize)]
struct SetpointMessage {
    vn: f32,
    ve: f32,
    vd: f32,
    yaw_rate: f32,
    engaged: bool,
}

#[derive(Serialize)]
struct GimbalGoalMessage {
    yaw_deg: f64,
    pitch_deg: f64,
}

impl Writer {
    fn run(&mut self, entries: &Receiver<Entry>) {
        for entry in entries {
            let frame = matches!(entry, Entry::Frame(..));
            self.write(entry);
            if frame {
                self.frames_queued.fetch_sub(1, Ordering::AcqRel);
            }
        }
    }

    fn ns(&self, at: Instant) -> u64 {
        u64::try_from(at.saturating_duration_since(self.meta.zero).as_nanos()).unwrap_or(u64::MAX)
    }

    fn count(&mut self, topic: &str, t_ns: u64) {
        *self.counts.entry(topic.to_string()).or_default() += 1;
        self.first_ns.get_or_insert(t_ns);
        self.last_ns = self.last_ns.max(t_ns);
    }

    /// Logs `value` as JSON on one of the JSON channels (which names its topic).
    fn json(&mut self, raw: &Arc<RawChannel>, t_ns: u64, value: &impl Serialize) {
        let zero = self.meta.zero;
        let bytes = match stamp::with_zero(zero, || serde_json::to_vec(value)) {
            Ok(bytes) => bytes,
            Err(error) => {
                tracing::warn!("recorder: cannot encode a {} message: {error}", raw.topic());
                return;
            }
        };
        raw.log_with_meta(&bytes, foxglove::PartialMetadata::with_log_time(t_ns));
        self.count(raw.topic(), t_ns);
    }

    fn write(&mut self, entry: Entry) {
        match entry {
            Entry::Tick(tick) => self.tick(&tick),
            Entry::Frame(frame, at) => self.frame(&frame, at),
            Entry::Attention {
                at,
                frame_at,
                fixations,
                heatmap,
            } => self.attention(at, frame_at, &fixations, heatmap),
            Entry::Occupancy { at, points } => self.occupancy(at, &points),
            Entry::Setpoint(sent) => {
                let c = sent.command;
                let message = SetpointMessage {
                    vn: c.vn,
                    ve: c.ve,
                    vd: c.vd,
                    yaw_rate: c.yaw_rate,
                    engaged: sent.engaged,
                };
                let t = self.ns(sent.sent_at);
                self.json(&self.channels.setpoints.clone(), t, &message);
            }
            Entry::Failsafe(at, event) => {
                let t = self.ns(at);
                let message = Log {
                    timestamp: Some(timestamp(t)),
                    level: foxglove::messages::log::Level::Warning as i32,
                    message: format!("{:?} {}", event.kind, event.reason),
                    name: "failsafe".into(),
                    ..Log::default()
                };
                self.channels.failsafe.log_with_time(&message, t);
                self.count(topic::FAILSAFE, t);
            }
        }
    }

    fn tick(&mut self, tick: &TickRecord) {
        let t = self.ns(tick.now);
        self.json(&self.channels.ticks.clone(), t, tick);
        if let Some(command) = &tick.outputs.command {
            let goal = GimbalGoalMessage {
                yaw_deg: command.gimbal.yaw_deg,
                pitch_deg: command.gimbal.pitch_deg,
            };
            self.json(&self.channels.gimbal_goal.clone(), t, &goal);
        }
        if let Some(telemetry) = &tick.inputs.telemetry {
            if self.gates.telemetry.admit(t) {
                self.json(&self.channels.telemetry.clone(), t, telemetry);
            }
        }
        if let Some(servo) = &tick.inputs.servo {
            if self.gates.gimbal_feedback.admit(t) {
                self.json(&self.channels.gimbal_feedback.clone(), t, servo);
            }
        }
        if self.gates.transforms.admit(t) {
            let telemetry = tick.inputs.telemetry.unwrap_or_default();
            let servo = tick.inputs.servo.map(|s| s.value);
            let message = transforms(t, &telemetry, servo.as_ref());
            self.channels.transforms.log_with_time(&message, t);
            self.count(topic::TRANSFORMS, t);
        }
    }

    fn frame(&mut self, frame: &Frame, at: Instant) {
        let t = self.ns(at);
        if !self.gates.frames.admit(t) {
            return;
        }
        let (w, h) = frame.colour_size();
        self.png.clear();
        let encoder = image::codecs::png::PngEncoder::new_with_quality(
            &mut self.png,
            image::codecs::png::CompressionType::Fast,
            image::codecs::png::FilterType::Sub,
        );
        if let Err(error) = image::ImageEncoder::write_image(
            encoder,
            frame.rgb(),
            w,
            h,
            image::ExtendedColorType::Rgb8,
        ) {
            tracing::warn!("recorder: cannot encode a frame: {error}");
            return;
        }
        let stamp = Some(timestamp(frame.stamp_ns));
        let colour = CompressedImage {
            timestamp: stamp,
            frame_id: CAMERA_FRAME.into(),
            data: self.png.clone().into(),
            format: "png".into(),
        };
        self.channels.colour.log_with_time(&colour, t);
        self.count(topic::COLOUR, t);
        let (dw, dh) = frame.depth_size();
        let depth: Vec<u8> = frame
            .depth_mm()
            .iter()
            .flat_map(|d| d.to_le_bytes())
            .collect();
        let depth = RawImage {
            timestamp: stamp,
            frame_id: CAMERA_FRAME.into(),
            width: dw,
            height: dh,
            encoding: "16UC1".into(),
            step: dw * 2,
            data: depth.into(),
        };
        self.channels.depth.log_with_time(&depth, t);
        self.count(topic::DEPTH, t);
    }

    fn attention(
        &mut self,
        at: Instant,
        frame_at: Instant,
        fixations: &[[f32; 2]],
        heatmap: Vec<f32>,
    ) {
        let t = self.ns(at);
        if !self.gates.attention.admit(t) {
            return;
        }
        // Stamped with the frame's arrival, so Foxglove lays it over the image it came from.
        let stamp = Some(timestamp(self.ns(frame_at)));
        let (w, h) = self.meta.heatmap_size;
        let image = RawImage {
            timestamp: stamp,
            frame_id: CAMERA_FRAME.into(),
            width: w,
            height: h,
            encoding: "32FC1".into(),
            step: w * 4,
            data: heatmap
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect::<Vec<u8>>()
                .into(),
        };
        self.channels.heatmap.log_with_time(&image, t);
        self.count(topic::HEATMAP, t);
        let points: Vec<Point2> = fixations
            .iter()
            .map(|&[x, y]| Point2 {
                x: f64::from(x),
                y: f64::from(y),
            })
            .collect();
        let yellow = Color {
            r: 1.0,
            g: 0.85,
            b: 0.1,
            a: 1.0,
        };
        let circles = points
            .iter()
            .enumerate()
            .map(|(i, p)| CircleAnnotation {
                timestamp: stamp,
                position: Some(*p),
                // The first fixation largest: the order reads at a glance.
                diameter: 24.0 - 2.0 * i as f64,
                thickness: 2.0,
                outline_color: Some(yellow),
                ..CircleAnnotation::default()
            })
            .collect();
        let annotations = ImageAnnotations {
            timestamp: stamp,
            circles,
            points: vec![PointsAnnotation {
                timestamp: stamp,
                r#type: points_annotation::Type::LineStrip as i32,
                points,
                outline_color: Some(yellow),
                thickness: 2.0,
                ..PointsAnnotation::default()
            }],
            ..ImageAnnotations::default()
        };
        self.channels.scanpath.log_with_time(&annotations, t);
        self.count(topic::SCANPATH, t);
    }

    fn occupancy(&mut self, at: Instant, points: &[[f32; 2]]) {
        let t = self.ns(at);
        if !self.gates.occupancy.admit(t) {
            return;
        }
        let field = |name: &str, offset: u32| PackedElementField {
            name: name.into(),
            offset,
            r#type: NumericType::Float32 as i32,
        };
        let data: Vec<u8> = points
            .iter()
            .flat_map(|&[x, y]| [x, y, 0.0f32])
            .flat_map(f32::to_le_bytes)
            .collect();
        let cloud = PointCloud {
            timestamp: Some(timestamp(t)),
            frame_id: VEHICLE_FRAME.into(),
            pose: None,
            point_stride: 12,
            fields: vec![field("x", 0), field("y", 4), field("z", 8)],
            data: data.into(),
        };
        self.channels.occupancy.log_with_time(&cloud, t);
        self.count(topic::OCCUPANCY, t);
    }

    fn close(
        self,
        mcap: Option<McapWriterHandle<BufWriter<File>>>,
        live: Option<foxglove::WebSocketServerHandle>,
        path: Option<PathBuf>,
        dropped: u64,
    ) -> Result<RecordingSummary> {
        if let Some(live) = live {
            live.stop().wait_blocking();
        }
        if let Some(mcap) = mcap {
            mcap.close().context("cannot finish the recording")?;
        }
        let bytes = path
            .as_ref()
            .and_then(|p| std::fs::metadata(p).ok())
            .map_or(0, |m| m.len());
        let duration_s = self
            .first_ns
            .map_or(0.0, |first| (self.last_ns - first) as f64 / 1e9);
        Ok(RecordingSummary {
            path,
            messages: self.counts,
            dropped,
            bytes,
            duration_s,
            mb_per_minute: if duration_s > 0.0 {
                bytes as f64 / 1e6 / duration_s * 60.0
            } else {
                0.0
            },
            live_port: None,
        })
    }
}

/// The colour and depth images' frame (optical: x right, y down, z forward).
pub const CAMERA_FRAME: &str = "camera";
/// The yaw-only vehicle frame of the occupancy grid (x forward, y right, z down).
pub const VEHICLE_FRAME: &str = "vehicle";

fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn quaternion(q: &UnitQuaternion<f32>) -> Quaternion {
    Quaternion {
        x: f64::from(q.i),
        y: f64::from(q.j),
        z: f64::from(q.k),
        w: f64::from(q.w),
    }
}

/// `world` (PX4's LOCAL_NED) -> `body` (FRD) -> `vehicle` (yaw only) and `gimbal` (the
/// servos' angles) -> `camera` (optical).
fn transforms(t: u64, telemetry: &Telemetry, servo: Option<&GimbalFeedback>) -> FrameTransforms {
    let stamp = Some(timestamp(t));
    let p = telemetry.position_ned;
    let link = |parent: &str, child: &str, translation: [f32; 3], rotation: UnitQuaternion<f32>| {
        FrameTransform {
            timestamp: stamp,
            parent_frame_id: parent.into(),
            child_frame_id: child.into(),
            translation: Some(Vector3 {
                x: f64::from(translation[0]),
                y: f64::from(translation[1]),
                z: f64::from(translation[2]),
            }),
            rotation: Some(quaternion(&rotation)),
        }
    };
    let (yaw_deg, pitch_deg) = servo
        .and_then(GimbalFeedback::angles_deg)
        .unwrap_or((0.0, 0.0));
    // Pan about the body's z (down: positive turns right), then tilt about y (positive up).
    let gimbal = UnitQuaternion::from_euler_angles(
        0.0,
        (pitch_deg as f32).to_radians(),
        (yaw_deg as f32).to_radians(),
    );
    // Optical axes in FRD: x right = body y, y down = body z, z forward = body x.
    let optical = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        nalgebra::Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0),
    ));
    FrameTransforms {
        transforms: vec![
            link("world", "body", [p.x, p.y, p.z], telemetry.attitude),
            link(
                "body",
                VEHICLE_FRAME,
                [0.0; 3],
                telemetry.attitude.inverse()
                    * UnitQuaternion::from_euler_angles(0.0, 0.0, telemetry.yaw),
            ),
            link("body", "gimbal", [0.0; 3], gimbal),
            link("gimbal", CAMERA_FRAME, [0.0; 3], optical),
        ],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_queue_drops_and_counts_instead_of_blocking() {
        let (queue, _entries) = crossbeam_channel::bounded(FRAME_BACKLOG + 2);
        let recorder = Recorder {
            queue,
            frames_queued: Arc::new(AtomicUsize::new(0)),
            dropped: Arc::new(AtomicU64::new(0)),
        };
        let at = crate::time::test_instant();
        // Frames beyond their own backlog are dropped while the queue has room...
        for _ in 0..FRAME_BACKLOG + 3 {
            recorder.send(Entry::Frame(Arc::new(Frame::new(2, 2, 2, 2)), at));
        }
        assert_eq!(recorder.dropped.load(Ordering::Relaxed), 3);
        // ...and anything once the queue is full.
        for _ in 0..4 {
            recorder.send(Entry::Failsafe(at, failsafe_event()));
        }
        assert_eq!(recorder.dropped.load(Ordering::Relaxed), 3 + 2);
        assert_eq!(
            recorder.frames_queued.load(Ordering::Relaxed),
            FRAME_BACKLOG
        );
    }

    fn failsafe_event() -> FailsafeEvent {
        FailsafeEvent {
            at_ms: 0,
            kind: crate::tick::failsafe::FailsafeEventKind::Released,
            reason: "hold",
        }
    }

    #[test]
    fn an_existing_recording_is_kept_and_the_next_one_numbered() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("flight.mcap");
        assert_eq!(free_path(&path), path);
        std::fs::write(&path, b"first").unwrap();
        assert_eq!(free_path(&path), dir.path().join("flight-1.mcap"));
        std::fs::write(dir.path().join("flight-1.mcap"), b"second").unwrap();
        assert_eq!(free_path(&path), dir.path().join("flight-2.mcap"));
    }

    #[test]
    fn an_unlimited_gate_admits_every_message_in_any_order() {
        let mut gate = Gate::new(0.0);
        assert!([50, 40, 40, 60, 10].iter().all(|&t| gate.admit(t)));
    }

    #[test]
    fn a_gate_keeps_its_rate_on_a_coarser_message_grid() {
        // 20 Hz of messages that arrive every 20 ms: one in every 2.5, not every 3.
        let mut gate = Gate::new(20.0);
        let admitted = (0..500u64).filter(|i| gate.admit(i * 20_000_000)).count();
        assert_eq!(admitted, 200);
        let mut every = Gate::new(0.0);
        assert!((0..10u64).all(|i| every.admit(i)));
    }

    #[test]
    fn transforms_put_the_camera_where_the_servos_point_it() {
        use crate::gimbal::{AxisFeedback, AxisReading, BusCounters};
        let telemetry = Telemetry::default();
        let axis = |angle_deg| AxisFeedback {
            goal_raw: 0,
            reading: Some(AxisReading {
                raw: 0,
                angle_deg,
                at: crate::time::test_instant(),
            }),
            timed_out: false,
        };
        let feedback = GimbalFeedback {
            yaw: axis(90.0),
            pitch: axis(0.0),
            counters: BusCounters::default(),
        };
        let message = transforms(0, &telemetry, Some(&feedback));
        let gimbal = message
            .transforms
            .iter()
            .find(|t| t.child_frame_id == "gimbal")
            .unwrap();
        let q = gimbal.rotation.unwrap();
        let rotation = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q.w as f32, q.x as f32, q.y as f32, q.z as f32,
        ));
        // Panned 90 degrees right: the gimbal's forward axis is the body's right.
        let forward = rotation * nalgebra::Vector3::x();
        assert!(
            (forward - nalgebra::Vector3::y()).norm() < 1e-6,
            "{forward}"
        );
        let camera = message
            .transforms
            .iter()
            .find(|t| t.child_frame_id == CAMERA_FRAME)
            .unwrap();
        let q = camera.rotation.unwrap();
        let optical = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q.w as f32, q.x as f32, q.y as f32, q.z as f32,
        ));
        // The optical z (into the image) is the gimbal's forward.
        assert!((optical * nalgebra::Vector3::z() - nalgebra::Vector3::x()).norm() < 1e-6);
    }

    #[test]
    fn the_foxglove_layout_shows_recorded_topics_and_fields() {
        use crate::gimbal::{AxisFeedback, AxisReading, BusCounters};
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/firmware-config/foxglove-layout.json"
        );
        let layout: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let zero = crate::time::test_instant();
        let axis = AxisFeedback {
            goal_raw: 0,
            reading: Some(AxisReading {
                raw: 0,
                angle_deg: 1.0,
                at: zero,
            }),
            timed_out: false,
        };
        let feedback = crate::bus::Stamped {
            value: GimbalFeedback {
                yaw: axis,
                pitch: axis,
                counters: BusCounters::default(),
            },
            at: zero,
        };
        let setpoint = SetpointMessage {
            vn: 0.0,
            ve: 0.0,
            vd: 0.0,
            yaw_rate: 0.0,
            engaged: true,
        };
        let goal = GimbalGoalMessage {
            yaw_deg: 0.0,
            pitch_deg: 0.0,
        };
        let json = |v: &dyn erased::Json| stamp::with_zero(zero, || v.to_value());
        let samples = [
            (topic::SETPOINTS, json(&setpoint)),
            (topic::GIMBAL_GOAL, json(&goal)),
            (topic::GIMBAL_FEEDBACK, json(&feedback)),
        ];
        let mut checked = 0;
        let mut strings = Vec::new();
        collect_strings(&layout, &mut strings);
        for text in strings.iter().filter(|s| s.starts_with('/')) {
            let (name, field) = text.split_once('.').unwrap_or((text, ""));
            assert!(
                topic::ALL.contains(&name),
                "the layout shows {name}, which is not recorded"
            );
            if let Some((_, sample)) = samples.iter().find(|(t, _)| *t == name) {
                let pointer = format!("/{}", field.replace('.', "/"));
                assert!(
                    sample.pointer(&pointer).is_some(),
                    "{text}: no such field in {sample}"
                );
                checked += 1;
            }
        }
        assert_eq!(checked, 8, "every plotted path was checked");
    }

    fn collect_strings<'a>(value: &'a serde_json::Value, out: &mut Vec<&'a str>) {
        match value {
            serde_json::Value::String(s) => out.push(s),
            serde_json::Value::Array(items) => items.iter().for_each(|v| collect_strings(v, out)),
            serde_json::Value::Object(map) => map.iter().for_each(|(key, v)| {
                out.push(key);
                collect_strings(v, out)
            }),
            _ => {}
        }
    }

    /// Serialisable values of different types in one array.
    mod erased {
        pub trait Json {
            fn to_value(&self) -> serde_json::Value;
        }
        impl<T: serde::Serialize> Json for T {
            fn to_value(&self) -> serde_json::Value {
                serde_json::to_value(self).unwrap()
            }
        }
    }
}
