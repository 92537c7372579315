//! The flight log: one JSON object per line, written by its own thread so that no pipeline
//! thread ever waits on the disk (records travel over a bounded channel; a full channel drops
//! and counts). The same thread keeps the per-stage latencies for the summary at exit.
//!
//! Every line has `t_ms` (milliseconds since start, monotonic) and `type`:
//! `setpoint` (every SET_POSITION_TARGET_LOCAL_NED sent), `telemetry` (each new sample the
//! supervisor sees), `servo` (each new gimbal reading the supervisor sees), `timing` (one stage
//! of one frame or step), `frame` (camera frames with their source seq), `failsafe`, `error`.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::Instant;

use crossbeam_channel::{Receiver, Sender};
use serde::Serialize;
use serde_json::json;

use crate::flight::{SentSetpoint, Telemetry};
use crate::gimbal::GimbalFeedback;
use crate::tick::failsafe::FailsafeEvent;

/// A pipeline stage whose latency is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Waiting for and decoding one camera frame.
    Camera,
    /// GazeLNN on one frame.
    Attention,
    /// Depth, heatmap registration and occupancy.
    Observation,
    /// `Policy::act`.
    Policy,
    /// Clamping, smoothing and rotation into LOCAL_NED.
    Shaping,
    /// Frame arrival to the setpoint built from it.
    EndToEnd,
}

impl Stage {
    pub const ALL: [Stage; 6] = [
        Stage::Camera,
        Stage::Attention,
        Stage::Observation,
        Stage::Policy,
        Stage::Shaping,
        Stage::EndToEnd,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Camera => "camera",
            Stage::Attention => "attention",
            Stage::Observation => "observation",
            Stage::Policy => "policy",
            Stage::Shaping => "shaping",
            Stage::EndToEnd => "end_to_end",
        }
    }
}

/// What the pipeline threads send the logger (small and `Copy` where it matters).
#[derive(Debug, Clone)]
pub enum Record {
    Telemetry(Instant, Telemetry),
    Servo(Instant, GimbalFeedback),
    Timing {
        at: Instant,
        stage: Stage,
        ms: f32,
    },
    Frame {
        at: Instant,
        seq: u64,
        stamp_ns: u64,
    },
    Failsafe(FailsafeEvent),
    Error(Instant, String),
}

/// p50 and p99 of one stage, in milliseconds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageLatency {
    pub stage: Stage,
    pub count: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
}

/// What the logger thread hands back.
#[derive(Debug, Clone, Default)]
pub struct LogTotals {
    pub stages: Vec<StageLatency>,
    pub lines: u64,
    pub write_errors: u64,
}

/// The logger thread's state.
pub struct FlightLog {
    started: Instant,
    out: Option<BufWriter<File>>,
    latencies: [Vec<f32>; 6],
    totals: LogTotals,
    /// The recorder, which gets every setpoint too.
    recorder: Option<crate::recording::Recorder>,
}

impl FlightLog {
    /// Creates (truncates) the log file, if any.
    pub fn create(path: Option<&Path>, started: Instant) -> std::io::Result<Self> {
        let out = match path {
            Some(path) => {
                if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
                    std::fs::create_dir_all(parent)?;
                }
                Some(BufWriter::new(File::create(path)?))
            }
            None => None,
        };
        Ok(Self {
            started,
            out,
            latencies: Default::default(),
            totals: LogTotals::default(),
            recorder: None,
        })
    }

    /// Hands every setpoint on to `recorder` as well.
    pub fn with_recorder(mut self, recorder: Option<crate::recording::Recorder>) -> Self {
        self.recorder = recorder;
        self
    }

    fn t_ms(&self, at: Instant) -> f64 {
        at.saturating_duration_since(self.started).as_secs_f64() * 1e3
    }

    fn write(&mut self, value: serde_json::Value) {
        if let Some(out) = &mut self.out {
            let ok =
                serde_json::to_writer(&mut *out, &value).is_ok() && out.write_all(b"\n").is_ok();
            if ok {
                self.totals.lines += 1;
            } else {
                self.totals.write_errors += 1;
            }
        }
    }

    pub fn setpoint(&mut self, sent: &SentSetpoint) {
        if let Some(recorder) = &self.recorder {
            recorder.send(crate::recording::writer::Entry::Setpoint(*sent));
        }
        let c = &sent.command;
        let line = json!({"t_ms": self.t_ms(sent.sent_at), "type": "setpoint",
            "vn": c.vn, "ve": c.ve, "vd": c.vd, "yaw_rate": c.yaw_rate, "engaged": sent.engaged});
        self.write(line);
    }

    pub fn record(&mut self, record: Record) {
        let line = match record {
            Record::Telemetry(at, t) => json!({"t_ms": self.t_ms(at), "type": "telemetry",
                "position_ned": [t.position_ned.x, t.position_ned.y, t.position_ned.z],
                "velocity_ned": [t.velocity_ned.x, t.velocity_ned.y, t.velocity_ned.z],
                "yaw": t.yaw, "armed": t.armed, "offboard": t.offboard,
                "px4_main_mode": t.px4_main_mode}),
            Record::Servo(at, f) => json!({"t_ms": self.t_ms(at), "type": "servo",
                "yaw_deg": f.yaw.reading.map(|r| r.angle_deg),
                "pitch_deg": f.pitch.reading.map(|r| r.angle_deg),
                "yaw_raw": f.yaw.reading.map(|r| r.raw), "pitch_raw": f.pitch.reading.map(|r| r.raw),
                "timed_out": f.servo_timeout(), "timeouts": f.counters.timeouts,
                "bad_checksums": f.counters.bad_checksums, "wrong_ids": f.counters.wrong_ids}),
            Record::Timing { at, stage, ms } => {
                self.latencies[stage as usize].push(ms);
                json!({"t_ms": self.t_ms(at), "type": "timing", "stage": stage, "ms": ms})
            }
            Record::Frame { at, seq, stamp_ns } => {
                json!({"t_ms": self.t_ms(at), "type": "frame", "seq": seq, "stamp_ns": stamp_ns})
            }
            Record::Failsafe(event) => json!({"t_ms": event.at_ms, "type": "failsafe",
                "kind": event.kind, "reason": event.reason}),
            Record::Error(at, message) => {
                json!({"t_ms": self.t_ms(at), "type": "error", "message": message})
            }
        };
        self.write(line);
    }

    /// Flushes and computes the latency table.
    pub fn finish(mut self) -> LogTotals {
        if let Some(out) = &mut self.out {
            if out.flush().is_err() {
                self.totals.write_errors += 1;
            }
        }
        for stage in Stage::ALL {
            let values = &mut self.latencies[stage as usize];
            values.sort_by(f32::total_cmp);
            self.totals.stages.push(StageLatency {
                stage,
                count: values.len(),
                p50_ms: crate::stats::percentile(values, 50.0),
                p99_ms: crate::stats::percentile(values, 99.0),
            });
        }
        self.totals
    }

    /// The logger loop: runs until every sender of both channels is gone.
    pub fn run(mut self, records: Receiver<Record>, sent: Receiver<SentSetpoint>) -> LogTotals {
        let never_r = crossbeam_channel::never();
        let never_s = crossbeam_channel::never();
        let (mut records, mut sent) = (Some(records), Some(sent));
        while records.is_some() || sent.is_some() {
            crossbeam_channel::select! {
                recv(records.as_ref().unwrap_or(&never_r)) -> msg => match msg {
                    Ok(record) => self.record(record),
                    Err(_) => records = None,
                },
                recv(sent.as_ref().unwrap_or(&never_s)) -> msg => match msg {
                    Ok(setpoint) => self.setpoint(&setpoint),
                    Err(_) => sent = None,
                },
            }
        }
        self.finish()
    }
}

/// A sender that never blocks: a full channel drops the record (and the logger is told how
/// many at the end through the summary's counter).
#[derive(Clone)]
pub struct LogSender {
    pub(crate) tx: Sender<Record>,
    pub(crate) dropped: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

impl LogSender {
    pub fn send(&self, record: Record) {
        if self.tx.try_send(record).is_err() {
            self.dropped
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
    }

    pub fn timing(&self, stage: Stage, at: Instant, elapsed: std::time::Duration) {
        self.send(Record::Timing {
            at,
            stage,
            ms: elapsed.as_secs_f32() * 1e3,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_json_lines_and_latencies() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log/flight.jsonl");
        let t0 = crate::time::test_instant();
        let (tx, rx) = crossbeam_channel::bounded(16);
        let (stx, srx) = crossbeam_channel::bounded::<SentSetpoint>(16);
        tx.send(Record::Timing {
            at: t0,
            stage: Stage::Policy,
            ms: 2.0,
        })
        .unwrap();
        tx.send(Record::Error(t0, "boom".into())).unwrap();
        drop((tx, stx));
        let totals = FlightLog::create(Some(&path), t0).unwrap().run(rx, srx);
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[0]["type"], "timing");
        assert_eq!(lines[0]["stage"], "policy");
        assert_eq!(lines[1]["message"], "boom");
        let policy = totals
            .stages
            .iter()
            .find(|s| s.stage == Stage::Policy)
            .unwrap();
        assert_eq!((policy.count, policy.p50_ms), (1, 2.0));
    }
}
