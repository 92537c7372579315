//! Replay: a recording's ticks through the flight core again, GazeLNN included.
//!
//! For every recorded tick, in order, on a manual clock set to the tick's time: the frames it
//! named are decoded from the camera topics, GazeLNN runs again on each attention output's
//! frame, and [`Core::tick`] gets the recorded telemetry, link health, servo feedback and
//! waypoint. Its outputs are compared with the recorded ones field by field. On the build that
//! recorded the flight they are equal bit for bit; on another build (or with another policy or
//! model) the report says where they first differ and by how much.

use std::collections::{HashMap, VecDeque};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde::Serialize;

use crate::camera::Frame;
use crate::config::Config;
use crate::perception::CameraModelConfig;
use crate::policy::CameraMode;
use crate::tick::{AttentionInput, Command, Core, FrameInput, TickInputs};
use crate::time::{stamp, Clock, ManualClock};

use super::tick::{FrameRef, RecordedOutputs, TickRecord};
use super::topic;

/// What to change on the way through.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Stop after this much of the recording (from the core's start).
    pub until: Option<Duration>,
    /// Fly another camera policy than the recorded config's.
    pub camera_mode: Option<CameraMode>,
    /// Another exported GazeLNN (a directory of graphs) instead of the recorded config's.
    pub model_dir: Option<PathBuf>,
    /// Where to write the replayed commands (JSON lines).
    pub commands_out: Option<PathBuf>,
}

/// The first place where replay and recording part.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Difference {
    /// Index of the tick.
    pub tick: usize,
    /// Seconds since the core started.
    pub t_s: f64,
    pub field: String,
    pub recorded: String,
    pub replayed: String,
    /// `replayed - recorded` for numbers.
    pub delta: Option<f64>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ReplayReport {
    pub ticks: usize,
    /// Ticks that sent a command.
    pub commands: usize,
    /// Ticks whose outputs differ from the recorded ones.
    pub differing_ticks: usize,
    pub first_difference: Option<Difference>,
    /// Largest |replayed - recorded| over every command field.
    pub max_command_delta: f64,
    /// GazeLNN runs, and those whose scanpath differs from the recorded one.
    pub attention_runs: usize,
    pub attention_differences: usize,
    /// Frames a policy step named that the recording does not hold (a lowered
    /// `[log.rates] frames_hz`, or entries the recorder dropped).
    pub missing_frames: usize,
    /// The recording ends in a damaged record (cut off mid-write): what the reader said. The
    /// ticks before it were replayed.
    pub cut_off: Option<String>,
}

impl ReplayReport {
    /// Bit for bit the recorded flight.
    pub fn identical(&self) -> bool {
        self.differing_ticks == 0 && self.attention_differences == 0 && self.missing_frames == 0
    }
}

/// A recording's messages, borrowed from the mapped file.
#[derive(Default)]
struct Recording<'a> {
    metadata: std::collections::BTreeMap<String, String>,
    ticks: Vec<std::borrow::Cow<'a, [u8]>>,
    /// By log time (the frame's arrival, ns).
    colour: HashMap<u64, std::borrow::Cow<'a, [u8]>>,
    depth: HashMap<u64, std::borrow::Cow<'a, [u8]>>,
    /// By log time (the attention output's publication, ns).
    scanpaths: HashMap<u64, std::borrow::Cow<'a, [u8]>>,
    /// Why reading stopped early: a recording cut off mid-write (power lost in flight) keeps
    /// its complete records, and replay runs those.
    cut_off: Option<String>,
}

impl<'a> Recording<'a> {
    fn read(bytes: &'a [u8]) -> Result<Self> {
        let mut recording = Self::default();
        let stream = mcap::MessageStream::new(bytes).context("not an MCAP file")?;
        for (seen, message) in stream.enumerate() {
            let message = match message {
                Ok(message) => message,
                Err(error) if seen == 0 => {
                    return Err(anyhow::Error::new(error).context("not an MCAP recording"))
                }
                Err(error) => {
                    recording.cut_off = Some(error.to_string());
                    break;
                }
            };
            let at = message.log_time;
            match message.channel.topic.as_str() {
                topic::TICKS => {
                    if recording.ticks.is_empty() {
                        recording.metadata = message.channel.metadata.clone();
                    }
                    recording.ticks.push(message.data);
                }
                topic::COLOUR => {
                    recording.colour.insert(at, message.data);
                }
                topic::DEPTH => {
                    recording.depth.insert(at, message.data);
                }
                topic::SCANPATH => {
                    recording.scanpaths.insert(at, message.data);
                }
                _ => {}
            }
        }
        anyhow::ensure!(
            !recording.ticks.is_empty(),
            "the recording has no {} messages: it was not written by gazepilot, or the \
             flight ended before the core ticked",
            topic::TICKS
        );
        Ok(recording)
    }

    fn meta(&self, key: &str) -> Result<&str> {
        self.metadata
            .get(key)
            .map(String::as_str)
            .with_context(|| format!("the {} channel has no {key:?} metadata", topic::TICKS))
    }

    /// The frame that arrived at `at` (ns), when both its images are recorded.
    fn frame(&self, reference: FrameRef, at_ns: u64) -> Result<Option<Frame>> {
        use prost::Message;
        let (Some(colour), Some(depth)) = (self.colour.get(&at_ns), self.depth.get(&at_ns)) else {
            return Ok(None);
        };
        let colour = foxglove::messages::CompressedImage::decode(colour.as_ref())
            .context("a damaged colour frame")?;
        let depth = foxglove::messages::RawImage::decode(depth.as_ref())
            .context("a damaged depth frame")?;
        let rgb = image::load_from_memory_with_format(&colour.data, image::ImageFormat::Png)
            .context("a colour frame that is not a PNG")?
            .to_rgb8();
        let mut frame = Frame::new(rgb.width(), rgb.height(), depth.width, depth.height);
        frame.rgb_mut().copy_from_slice(rgb.as_raw());
        anyhow::ensure!(
            depth.data.len() == frame.depth_mm().len() * 2,
            "a depth frame of {} bytes for {}x{} 16UC1",
            depth.data.len(),
            depth.width,
            depth.height
        );
        for (d, bytes) in frame
            .depth_mm_mut()
            .iter_mut()
            .zip(depth.data.chunks_exact(2))
        {
            *d = u16::from_le_bytes([bytes[0], bytes[1]]);
        }
        frame.seq = reference.seq;
        frame.stamp_ns = colour.timestamp.map_or(0, |t| {
            u64::from(t.sec()) * 1_000_000_000 + u64::from(t.nsec())
        });
        Ok(Some(frame))
    }

    /// The recorded scanpath published at `at_ns`.
    fn scanpath(&self, at_ns: u64) -> Option<Vec<[f32; 2]>> {
        use prost::Message;
        let data = self.scanpaths.get(&at_ns)?;
        let annotations = foxglove::messages::ImageAnnotations::decode(data.as_ref()).ok()?;
        let line = annotations.points.first()?;
        Some(
            line.points
                .iter()
                .map(|p| [p.x as f32, p.y as f32])
                .collect(),
        )
    }
}

/// The frames lately used, decoded, by arrival (ns); `None`: not in the recording.
struct Frames {
    cache: VecDeque<(u64, Option<Arc<Frame>>)>,
    empty: Arc<Frame>,
}

impl Frames {
    /// Decodes the frame that arrived at `at_ns` unless it is cached; whether it is recorded.
    fn load(&mut self, recording: &Recording, reference: FrameRef, at_ns: u64) -> Result<bool> {
        if !self.cache.iter().any(|(at, _)| *at == at_ns) {
            if self.cache.len() == 8 {
                self.cache.pop_front();
            }
            let frame = recording.frame(reference, at_ns)?.map(Arc::new);
            self.cache.push_back((at_ns, frame));
        }
        Ok(self.cache.iter().any(|(at, f)| *at == at_ns && f.is_some()))
    }

    /// A loaded frame; a 1x1 black one where the recording has none.
    fn get(&self, at_ns: u64) -> &Arc<Frame> {
        self.cache
            .iter()
            .find(|(at, _)| *at == at_ns)
            .and_then(|(_, f)| f.as_ref())
            .unwrap_or(&self.empty)
    }
}

/// Replays the recording at `path`.
pub fn replay(path: &Path, options: &ReplayOptions) -> Result<ReplayReport> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    // SAFETY: the map is only read; a recording changed on disk while replayed gives wrong
    // frames or a decode error, not undefined behaviour of ours beyond that read.
    let map = unsafe { memmap2::Mmap::map(&file) }
        .with_context(|| format!("cannot map {}", path.display()))?;
    let recording =
        Recording::read(&map).with_context(|| format!("cannot read {}", path.display()))?;

    let mut config: Config = serde_json::from_str(recording.meta("config")?)
        .context("the recorded config does not parse with this build")?;
    if let Some(mode) = options.camera_mode {
        config.policy.camera_mode = mode;
    }
    if let Some(dir) = &options.model_dir {
        config.attention.model_dir = Some(dir.clone());
    }
    let camera_model: Option<CameraModelConfig> = match recording.metadata.get("camera_model") {
        Some(json) => Some(serde_json::from_str(json).context("the recorded camera model")?),
        None => None,
    };
    let started_ns: u64 = recording
        .meta("started_ns")?
        .parse()
        .context("started_ns")?;
    let clock = ManualClock::new(started_ns);
    let zero = clock.zero();
    let ns = |at: Instant| {
        u64::try_from(at.saturating_duration_since(zero).as_nanos()).unwrap_or(u64::MAX)
    };
    let mut core = Core::new(&config, camera_model, None, clock.now())?;
    let attention = &config.attention;
    let mut model = attention.enabled.then(|| attention.load()).transpose()?;
    let (hw, hh) = config.attention.heatmap_size();
    let mut heatmap = vec![0.0f32; hw as usize * hh as usize];
    let mut fixations: Vec<[f32; 2]> = Vec::new();
    let mut last_attention: Option<Instant> = None;
    let mut frames = Frames {
        cache: VecDeque::new(),
        empty: Arc::new(Frame::new(1, 1, 1, 1)),
    };
    let mut commands_out = match &options.commands_out {
        Some(path) => Some(std::io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("cannot create {}", path.display()))?,
        )),
        None => None,
    };
    let progress = indicatif::ProgressBar::new(recording.ticks.len() as u64).with_style(
        indicatif::ProgressStyle::with_template("replay {bar:40} {pos}/{len} ticks {eta}")
            .expect("a valid template"),
    );
    let mut report = ReplayReport {
        cut_off: recording.cut_off.clone(),
        ..ReplayReport::default()
    };
    if let Some(why) = &report.cut_off {
        tracing::warn!(
            "{} ends in a damaged record ({why}): replaying the {} ticks before it",
            path.display(),
            recording.ticks.len()
        );
    }
    let mut image = image::RgbImage::new(1, 1);
    for (index, data) in recording.ticks.iter().enumerate() {
        let tick: TickRecord = stamp::with_zero(zero, || serde_json::from_slice(data))
            .with_context(|| format!("tick {index} does not parse with this build"))?;
        let t = tick.now.saturating_duration_since(zero);
        if options
            .until
            .is_some_and(|until| t > until + Duration::from_nanos(started_ns))
        {
            break;
        }
        clock.set(t);
        let inputs = &tick.inputs;
        let frame_ns = inputs.frame.map(|f| ns(f.at));
        if let Some(frame) = inputs.frame {
            let recorded = frames.load(&recording, frame, ns(frame.at))?;
            report.missing_frames += usize::from(tick.outputs.policy_step && !recorded);
        }
        let attention_ns = inputs.attention.map(|a| ns(a.frame.at));
        let attention_recorded = match inputs.attention {
            Some(attention) => frames.load(&recording, attention.frame, ns(attention.frame.at))?,
            None => false,
        };
        // GazeLNN again, once per attention output, on the frame it ran on: where a policy
        // step can read its heatmap (an output replaced between two steps was never used, and
        // its frame was not recorded).
        if let Some(attention) = inputs.attention.filter(|_| tick.outputs.policy_step) {
            if last_attention != Some(attention.at) {
                last_attention = Some(attention.at);
                if !attention_recorded {
                    report.missing_frames += 1;
                } else if let Some(model) = model.as_mut() {
                    let frame = frames.get(ns(attention.frame.at));
                    let (w, h) = frame.colour_size();
                    if image.dimensions() != (w, h) {
                        image = image::RgbImage::new(w, h);
                    }
                    image.copy_from_slice(frame.rgb());
                    let scanpath = model.predict(&image)?;
                    scanpath.heatmap_into(
                        hw as usize,
                        hh as usize,
                        config.attention.heatmap_sigma,
                        &mut heatmap,
                    );
                    fixations.clone_from(&scanpath.fixations);
                    report.attention_runs += 1;
                    if recording.scanpath(ns(attention.at)).as_ref() != Some(&fixations) {
                        report.attention_differences += 1;
                    }
                }
            }
        }
        let tick_inputs = TickInputs {
            frame: inputs.frame.zip(frame_ns).map(|(f, at_ns)| FrameInput {
                frame: frames.get(at_ns),
                at: f.at,
            }),
            attention: inputs
                .attention
                .zip(attention_ns)
                .map(|(a, at_ns)| AttentionInput {
                    frame: FrameInput {
                        frame: frames.get(at_ns),
                        at: a.frame.at,
                    },
                    heatmap: &heatmap,
                    fixations: &fixations,
                    at: a.at,
                }),
            telemetry: inputs.telemetry.as_ref(),
            flight: inputs.flight,
            servo: inputs.servo.as_ref(),
            waypoint: inputs.waypoint,
            thread_failed: inputs.thread_failed,
        };
        let now = clock.now();
        let out = core.tick(&tick_inputs, now);
        let replayed = RecordedOutputs::from(&out);
        report.ticks += 1;
        if let Some(command) = &replayed.command {
            report.commands += 1;
            if let Some(writer) = commands_out.as_mut() {
                let line = CommandLine::of(t, command, replayed.holding);
                writeln!(writer, "{}", serde_json::to_string(&line)?)?;
            }
        }
        if let Some(recorded) = &tick.outputs.command {
            if let Some(command) = &replayed.command {
                report.max_command_delta = report
                    .max_command_delta
                    .max(command_delta(recorded, command));
            }
        }
        if let Some(difference) = compare(&tick.outputs, &replayed) {
            report.differing_ticks += 1;
            report.first_difference.get_or_insert(Difference {
                tick: index,
                t_s: (t - Duration::from_nanos(started_ns)).as_secs_f64(),
                ..difference
            });
        }
        progress.inc(1);
    }
    progress.finish_and_clear();
    if let Some(mut writer) = commands_out {
        writer.flush()?;
    }
    Ok(report)
}

/// One replayed command, as written to `--commands`.
#[derive(Serialize)]
struct CommandLine {
    t_s: f64,
    vn: f32,
    ve: f32,
    vd: f32,
    yaw_rate: f32,
    gimbal_yaw_deg: f64,
    gimbal_pitch_deg: f64,
    holding: bool,
}

impl CommandLine {
    fn of(t: Duration, command: &Command, holding: bool) -> Self {
        let v = &command.velocity;
        Self {
            t_s: t.as_secs_f64(),
            vn: v.vn,
            ve: v.ve,
            vd: v.vd,
            yaw_rate: v.yaw_rate,
            gimbal_yaw_deg: command.gimbal.yaw_deg,
            gimbal_pitch_deg: command.gimbal.pitch_deg,
            holding,
        }
    }
}

fn command_fields(c: &Command) -> [(&'static str, f64); 6] {
    let v = &c.velocity;
    [
        ("command.vn", f64::from(v.vn)),
        ("command.ve", f64::from(v.ve)),
        ("command.vd", f64::from(v.vd)),
        ("command.yaw_rate", f64::from(v.yaw_rate)),
        ("command.gimbal.yaw_deg", c.gimbal.yaw_deg),
        ("command.gimbal.pitch_deg", c.gimbal.pitch_deg),
    ]
}

fn command_delta(recorded: &Command, replayed: &Command) -> f64 {
    command_fields(recorded)
        .iter()
        .zip(command_fields(replayed))
        .map(|((_, a), (_, b))| (b - a).abs())
        .fold(0.0, f64::max)
}

/// The first field where `replayed` differs from `recorded` (bits, not tolerance).
fn compare(recorded: &RecordedOutputs, replayed: &RecordedOutputs) -> Option<Difference> {
    let differ = |field: &str, a: String, b: String, delta: Option<f64>| {
        Some(Difference {
            tick: 0,
            t_s: 0.0,
            field: field.into(),
            recorded: a,
            replayed: b,
            delta,
        })
    };
    if recorded.holding != replayed.holding {
        return differ(
            "holding",
            recorded.holding.to_string(),
            replayed.holding.to_string(),
            None,
        );
    }
    if recorded.reasons != replayed.reasons {
        return differ(
            "reasons",
            crate::tick::failsafe::reason::names(recorded.reasons).join(","),
            crate::tick::failsafe::reason::names(replayed.reasons).join(","),
            None,
        );
    }
    if recorded.rejected != replayed.rejected {
        return differ(
            "rejected",
            format!("{:?}", recorded.rejected),
            format!("{:?}", replayed.rejected),
            None,
        );
    }
    match (&recorded.command, &replayed.command) {
        (Some(a), Some(b)) => {
            for ((field, x), (_, y)) in command_fields(a).iter().zip(command_fields(b)) {
                if x.to_bits() != y.to_bits() {
                    return differ(field, x.to_string(), y.to_string(), Some(y - x));
                }
            }
            if a.velocity.stamp != b.velocity.stamp {
                return differ(
                    "command.stamp",
                    "recorded".into(),
                    "another time".into(),
                    None,
                );
            }
        }
        (None, None) => {}
        (a, b) => {
            return differ(
                "command",
                format!("{}", a.is_some()),
                format!("{}", b.is_some()),
                None,
            )
        }
    }
    if (recorded.policy_step, recorded.held_step) != (replayed.policy_step, replayed.held_step) {
        return differ(
            "policy_step/held_step",
            format!("{}/{}", recorded.policy_step, recorded.held_step),
            format!("{}/{}", replayed.policy_step, replayed.held_step),
            None,
        );
    }
    None
}
