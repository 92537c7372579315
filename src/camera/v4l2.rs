//! The RealSense D455 over plain V4L2 (the kernel's uvcvideo driver, no librealsense): the
//! colour stream as YUYV and the depth stream as Z16 on two separate `/dev/videoN` nodes.
//!
//! Finding the nodes: the D455 exposes several (depth, infrared, colour, metadata).
//! `v4l2-ctl --list-devices` groups them by camera and `v4l2-ctl -d /dev/videoN --list-formats`
//! shows `Z16` on the depth node and `YUYV` on the colour node. Udev rules that give them stable
//! names (`/dev/d455-depth`, `/dev/d455-colour`) keep a config valid across reboots.
//!
//! The streams are not hardware-synchronised over V4L2: each call takes the newest colour frame
//! and then the newest depth frame, stamped with the injected clock when the colour frame was
//! dequeued (the kernel's buffer timestamps are not exposed by `linuxvideo`). At 30 Hz the two
//! are at most one frame period apart.
//!
//! Decoding lives in pure functions ([`decode_yuyv_bt601`], [`decode_z16`]), tested without a
//! device; the I/O is a thin loop around `linuxvideo` (pure Rust, so the binary stays static)
//! plus one `poll(2)` so that a stalled camera is an error instead of a hang.

use std::os::fd::{AsRawFd, RawFd};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use linuxvideo::format::{PixFormat, PixelFormat};
use linuxvideo::stream::ReadStream;
use linuxvideo::{BufType, CapabilityFlags, Device, Fract};

use super::{CameraError, CameraSource, Clock, Frame, FrameStatus, SourceInfo, V4l2Config};
use crate::perception::CameraModelConfig;

/// V4L2's `V4L2_PIX_FMT_Z16`: 16-bit little-endian depth.
pub const PIX_FMT_Z16: PixelFormat = PixelFormat::from_fourcc(*b"Z16 ");
/// V4L2's `V4L2_PIX_FMT_YUYV`: packed 4:2:2, `Y0 U Y1 V` per two pixels.
pub const PIX_FMT_YUYV: PixelFormat = PixelFormat::YUYV;

/// A buffer that does not hold the image its size and stride promise.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("{format} buffer holds {got} bytes, expected at least {expected} ({width}x{height}, {stride} bytes a row)")]
    ShortSource {
        format: &'static str,
        got: usize,
        expected: usize,
        width: u32,
        height: u32,
        stride: usize,
    },
    #[error("{format}: row stride {stride} is below the {min} bytes a {width}-pixel row needs")]
    Stride {
        format: &'static str,
        stride: usize,
        min: usize,
        width: u32,
    },
    #[error("{format}: output holds {got} values, expected {expected}")]
    Destination {
        format: &'static str,
        got: usize,
        expected: usize,
    },
    #[error(
        "YUYV width {0} is odd: each 4-byte group holds two pixels, so the width must be even"
    )]
    OddWidth(u32),
}

/// Both formats take two source bytes a pixel (YUYV: 4 bytes per 2 pixels; Z16: one u16).
const SOURCE_BYTES_PER_PIXEL: usize = 2;

/// Checks the source/destination lengths shared by both decoders.
fn check_buffers(
    format: &'static str,
    src_len: usize,
    width: u32,
    height: u32,
    stride: usize,
    dst_len: usize,
    dst_per_pixel: usize,
) -> Result<(), DecodeError> {
    let row = width as usize * SOURCE_BYTES_PER_PIXEL;
    if stride < row {
        return Err(DecodeError::Stride {
            format,
            stride,
            min: row,
            width,
        });
    }
    let expected_dst = width as usize * height as usize * dst_per_pixel;
    if dst_len != expected_dst {
        return Err(DecodeError::Destination {
            format,
            got: dst_len,
            expected: expected_dst,
        });
    }
    // The last row need not be padded to the full stride.
    let expected_src = if height == 0 {
        0
    } else {
        stride * (height as usize - 1) + row
    };
    if src_len < expected_src {
        return Err(DecodeError::ShortSource {
            format,
            got: src_len,
            expected: expected_src,
            width,
            height,
            stride,
        });
    }
    Ok(())
}

/// YUYV (limited-range BT.601, as UVC cameras and the D455 send it) to RGB8.
///
/// The fixed-point form librealsense uses: with `c = Y - 16`, `d = U - 128`, `e = V - 128`,
/// `R = (298c + 409e + 128) >> 8`, `G = (298c - 100d - 208e + 128) >> 8`,
/// `B = (298c + 516d + 128) >> 8`, each clamped to 0..=255 (298/256 = 1.164, 409/256 = 1.596,
/// 100/256 = 0.391, 208/256 = 0.813, 516/256 = 2.016: the BT.601 coefficients).
/// `stride` is the source's bytes per row (`bytesperline`, at least `2 * width`).
pub fn decode_yuyv_bt601(
    src: &[u8],
    width: u32,
    height: u32,
    stride: usize,
    rgb: &mut [u8],
) -> Result<(), DecodeError> {
    if !width.is_multiple_of(2) {
        return Err(DecodeError::OddWidth(width));
    }
    check_buffers("YUYV", src.len(), width, height, stride, rgb.len(), 3)?;
    let row_in = width as usize * SOURCE_BYTES_PER_PIXEL;
    let row_out = width as usize * 3;
    if row_out == 0 {
        return Ok(());
    }
    for (y, out_row) in rgb.chunks_exact_mut(row_out).enumerate() {
        let in_row = &src[y * stride..y * stride + row_in];
        for (group, out) in in_row.chunks_exact(4).zip(out_row.chunks_exact_mut(6)) {
            let d = i32::from(group[1]) - 128;
            let e = i32::from(group[3]) - 128;
            // The chroma terms are shared by the pair of pixels.
            let r_chroma = 409 * e + 128;
            let g_chroma = -100 * d - 208 * e + 128;
            let b_chroma = 516 * d + 128;
            for (luma, px) in [group[0], group[2]]
                .into_iter()
                .zip(out.chunks_exact_mut(3))
            {
                let c = 298 * (i32::from(luma) - 16);
                px[0] = clamp_u8((c + r_chroma) >> 8);
                px[1] = clamp_u8((c + g_chroma) >> 8);
                px[2] = clamp_u8((c + b_chroma) >> 8);
            }
        }
    }
    Ok(())
}

fn clamp_u8(value: i32) -> u8 {
    value.clamp(0, 255) as u8
}

/// Z16 (16-bit little-endian depth, 0 = no measurement) to millimetres.
///
/// `depth_unit_mm` is the size of one Z16 step in millimetres: 1.0 for the D455's default depth
/// units of 0.001 m; other units are rounded to the nearest millimetre and saturate at 65535 mm.
/// Zero stays zero (no measurement) whatever the unit.
pub fn decode_z16(
    src: &[u8],
    width: u32,
    height: u32,
    stride: usize,
    depth_unit_mm: f32,
    depth_mm: &mut [u16],
) -> Result<(), DecodeError> {
    check_buffers("Z16", src.len(), width, height, stride, depth_mm.len(), 1)?;
    let row_in = width as usize * SOURCE_BYTES_PER_PIXEL;
    let row_out = width as usize;
    if row_out == 0 {
        return Ok(());
    }
    let unit_is_mm = depth_unit_mm == 1.0;
    for (y, out_row) in depth_mm.chunks_exact_mut(row_out).enumerate() {
        let in_row = &src[y * stride..y * stride + row_in];
        for (bytes, out) in in_row.chunks_exact(2).zip(out_row.iter_mut()) {
            let raw = u16::from_le_bytes([bytes[0], bytes[1]]);
            *out = if unit_is_mm {
                raw
            } else {
                // `as` saturates: anything beyond 65535 mm becomes 65535.
                (f32::from(raw) * depth_unit_mm).round() as u16
            };
        }
    }
    Ok(())
}

/// What to ask each node for.
#[derive(Debug, Clone, PartialEq)]
struct V4l2StreamRequest {
    pub device: PathBuf,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
}

/// One negotiated, streaming capture node.
struct CaptureStream {
    device: PathBuf,
    stream: ReadStream,
    width: u32,
    height: u32,
    stride: usize,
}

impl CaptureStream {
    /// Opens `request.device`, checks that it is a streaming capture node offering `format`,
    /// negotiates the exact size and starts streaming.
    fn open(
        request: &V4l2StreamRequest,
        format: PixelFormat,
        role: &str,
    ) -> Result<Self, CameraError> {
        let path = request.device.clone();
        let device_error = |message: String| CameraError::Device {
            device: path.clone(),
            message,
        };
        let io = |action| device_io(&path, action);
        let device = Device::open(&path).map_err(|source| CameraError::OpenDevice {
            device: path.clone(),
            source,
        })?;
        let caps = device.capabilities().map_err(io("VIDIOC_QUERYCAP"))?;
        let needed = CapabilityFlags::VIDEO_CAPTURE | CapabilityFlags::STREAMING;
        if !caps.device_capabilities().contains(needed) {
            return Err(device_error(format!(
                "`{}` has capabilities {:?}, expected VIDEO_CAPTURE and STREAMING (the {role} node of the D455)",
                caps.card(),
                caps.device_capabilities()
            )));
        }
        let offered: Vec<PixelFormat> = device
            .formats(BufType::VIDEO_CAPTURE)
            .filter_map(Result::ok)
            .map(|desc| desc.pixel_format())
            .collect();
        if !offered.contains(&format) {
            return Err(device_error(format!(
                "offers formats {offered:?}, expected {format} for the {role} stream (is this the D455's {role} node?)"
            )));
        }
        let capture = device
            .video_capture(PixFormat::new(request.width, request.height, format))
            .map_err(io("VIDIOC_S_FMT"))?;
        let negotiated = capture.format();
        if negotiated.pixel_format() != format
            || negotiated.width() != request.width
            || negotiated.height() != request.height
        {
            return Err(device_error(format!(
                "negotiated {}x{} {}, expected {}x{} {format} (`v4l2-ctl -d {} --list-formats-ext` lists the modes)",
                negotiated.width(),
                negotiated.height(),
                negotiated.pixel_format(),
                request.width,
                request.height,
                path.display()
            )));
        }
        let stride = negotiated.bytes_per_line() as usize;
        let stride = if stride == 0 {
            request.width as usize * 2
        } else {
            stride
        };
        let interval = capture
            .set_frame_interval(Fract::new(1, request.fps))
            .map_err(io("VIDIOC_S_PARM"))?;
        tracing::info!(
            device = %path.display(),
            role,
            width = request.width,
            height = request.height,
            %format,
            frame_interval = %interval,
            "camera stream negotiated"
        );
        let stream = capture
            .into_stream()
            .map_err(io("VIDIOC_REQBUFS/STREAMON"))?;
        Ok(Self {
            device: path,
            stream,
            width: request.width,
            height: request.height,
            stride,
        })
    }

    fn io_error(&self, action: &'static str, source: std::io::Error) -> CameraError {
        device_io(&self.device, action)(source)
    }

    /// Waits for a filled buffer, then hands the newest one to `decode` (older ones that were
    /// already waiting are decoded too and overwritten: with two buffers, at most one extra).
    fn read_newest(
        &mut self,
        timeout: Duration,
        expected_interval_ms: u64,
        mut decode: impl FnMut(&[u8]) -> Result<(), DecodeError>,
    ) -> Result<(), CameraError> {
        if !wait_readable(self.stream.as_raw_fd(), timeout).map_err(|e| self.io_error("poll", e))? {
            return Err(CameraError::Timeout {
                device: self.device.clone(),
                waited: timeout,
                expected_interval_ms,
            });
        }
        loop {
            let decoded = self
                .stream
                .dequeue(|buffer| Ok(decode(&buffer).map_err(|e| (e, buffer.is_error()))))
                .map_err(|e| self.io_error("VIDIOC_DQBUF", e))?;
            if let Err((err, flagged)) = decoded {
                let hint = if flagged {
                    " (the driver flagged the buffer as corrupt)"
                } else {
                    ""
                };
                return Err(CameraError::Device {
                    device: self.device.clone(),
                    message: format!("{err}{hint}"),
                });
            }
            if self
                .stream
                .will_block()
                .map_err(|e| self.io_error("VIDIOC_QUERYBUF", e))?
            {
                return Ok(());
            }
        }
    }
}

/// `poll(2)` for readability: `Ok(false)` on timeout. Retries when a signal interrupts it.
fn wait_readable(fd: RawFd, timeout: Duration) -> std::io::Result<bool> {
    let timeout_ms = libc::c_int::try_from(timeout.as_millis()).unwrap_or(libc::c_int::MAX);
    loop {
        let mut pollfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: `pollfd` is a valid, exclusively borrowed array of one element for the call's
        // duration, and `fd` is owned by the stream that outlives it.
        let ready = unsafe { libc::poll(&mut pollfd, 1, timeout_ms) };
        if ready < 0 {
            let err = std::io::Error::last_os_error();
            if err.kind() == std::io::ErrorKind::Interrupted {
                continue;
            }
            return Err(err);
        }
        if ready == 0 {
            return Ok(false);
        }
        if pollfd.revents & (libc::POLLERR | libc::POLLHUP | libc::POLLNVAL) != 0
            && pollfd.revents & libc::POLLIN == 0
        {
            return Err(std::io::Error::other(
                "device reported an error or hang-up (unplugged?)",
            ));
        }
        return Ok(true);
    }
}

/// The D455's colour and depth nodes as one [`CameraSource`].
pub struct V4l2Source {
    colour: CaptureStream,
    depth: CaptureStream,
    depth_unit_mm: f32,
    timeout: Duration,
    expected_interval_ms: u64,
    clock: Arc<dyn Clock>,
    next_seq: u64,
    info: SourceInfo,
}

impl V4l2Source {
    /// Opens both nodes and starts streaming. A missing node is [`CameraError::OpenDevice`]
    /// naming its path; a node without the expected format or mode says what it offers.
    /// `model` (the intrinsics and extrinsics to record alongside the frames) is rescaled to
    /// the negotiated modes when given at another resolution of the same field of view.
    pub fn open(
        config: &V4l2Config,
        model: Option<CameraModelConfig>,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, CameraError> {
        if !config.colour_width.is_multiple_of(2) {
            return Err(CameraError::Device {
                device: config.colour_device.clone(),
                message: DecodeError::OddWidth(config.colour_width).to_string(),
            });
        }
        let request = |device: &PathBuf, width, height| V4l2StreamRequest {
            device: device.clone(),
            width,
            height,
            fps: config.fps,
        };
        let colour = request(
            &config.colour_device,
            config.colour_width,
            config.colour_height,
        );
        let depth = request(
            &config.depth_device,
            config.depth_width,
            config.depth_height,
        );
        let colour = CaptureStream::open(&colour, PIX_FMT_YUYV, "colour")?;
        let depth = CaptureStream::open(&depth, PIX_FMT_Z16, "depth")?;
        let fps = config.fps.max(1);
        let info = SourceInfo {
            description: format!(
                "v4l2 colour {} + depth {}",
                config.colour_device.display(),
                config.depth_device.display()
            ),
            colour_width: colour.width,
            colour_height: colour.height,
            depth_width: depth.width,
            depth_height: depth.height,
            fps: Some(fps as f32),
            // Recorded intrinsics must describe the recorded images: rescale them to the modes.
            model: model.map(|model| CameraModelConfig {
                colour: model.colour.scaled_to(colour.width, colour.height),
                depth: model.depth.scaled_to(depth.width, depth.height),
                ..model
            }),
        };
        Ok(Self {
            colour,
            depth,
            depth_unit_mm: config.depth_unit_mm,
            timeout: Duration::from_millis(config.timeout_ms),
            expected_interval_ms: 1000 / u64::from(fps),
            clock,
            next_seq: 0,
            info,
        })
    }
}

/// A failed ioctl or read on `device`, as a [`CameraError`].
fn device_io(device: &Path, action: &'static str) -> impl FnOnce(std::io::Error) -> CameraError {
    let device = device.to_path_buf();
    move |source| CameraError::DeviceIo {
        device,
        action,
        source,
    }
}

impl CameraSource for V4l2Source {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn next_frame(&mut self, into: &mut Frame) -> Result<FrameStatus, CameraError> {
        into.resize_colour(self.colour.width, self.colour.height);
        into.resize_depth(self.depth.width, self.depth.height);
        let (width, height, stride) = (self.colour.width, self.colour.height, self.colour.stride);
        let rgb = into.rgb_mut();
        self.colour
            .read_newest(self.timeout, self.expected_interval_ms, |bytes| {
                decode_yuyv_bt601(bytes, width, height, stride, rgb)
            })?;
        let stamp_ns = self.clock.now_ns();
        let (width, height, stride) = (self.depth.width, self.depth.height, self.depth.stride);
        let unit = self.depth_unit_mm;
        let depth = into.depth_mm_mut();
        self.depth
            .read_newest(self.timeout, self.expected_interval_ms, |bytes| {
                decode_z16(bytes, width, height, stride, unit, depth)
            })?;
        into.seq = self.next_seq;
        into.stamp_ns = stamp_ns;
        self.next_seq += 1;
        Ok(FrameStatus::Frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::MonotonicClock;

    #[test]
    fn yuyv_black_white_and_grey_follow_the_limited_range() {
        // Y = 16 is black, Y = 235 white (298 * 219 + 128 = 65390, >> 8 = 255),
        // Y = 126 grey (298 * 110 + 128 = 32908, >> 8 = 128), all with neutral chroma.
        let src = [16, 128, 235, 128, 126, 128, 126, 128];
        let mut rgb = [0u8; 12];
        decode_yuyv_bt601(&src, 4, 1, 8, &mut rgb).unwrap();
        assert_eq!(rgb, [0, 0, 0, 255, 255, 255, 128, 128, 128, 128, 128, 128]);
    }

    #[test]
    fn yuyv_saturated_colours_decode_to_their_primaries() {
        // BT.601 studio-swing red is (Y, U, V) = (81, 90, 240): c = 65, d = -38, e = 112:
        // R = (19370 + 45808 + 128) >> 8 = 255, G = (19370 + 3800 - 23296 + 128) >> 8 = 0,
        // B = (19370 - 19608 + 128) >> 8 = -1 -> 0.
        // Blue is (41, 240, 110): c = 25, d = 112, e = -18:
        // R = (7450 - 7362 + 128) >> 8 = 0, G = (7450 - 11200 + 3744 + 128) >> 8 = 0,
        // B = (7450 + 57792 + 128) >> 8 = 255.
        let src = [81, 90, 81, 240, 41, 240, 41, 110];
        let mut rgb = [0u8; 12];
        decode_yuyv_bt601(&src, 4, 1, 8, &mut rgb).unwrap();
        assert_eq!(rgb, [255, 0, 0, 255, 0, 0, 0, 0, 255, 0, 0, 255]);
    }

    #[test]
    fn yuyv_chroma_is_shared_by_the_pair_and_luma_is_not() {
        // One group: Y0 = 100, U = 150, Y1 = 50, V = 100. d = 22, e = -28.
        // Pixel 0: c = 298 * 84 = 25032: R = (25032 - 11452 + 128) >> 8 = 13708 >> 8 = 53,
        // G = (25032 - 2200 + 5824 + 128) >> 8 = 28784 >> 8 = 112,
        // B = (25032 + 11352 + 128) >> 8 = 36512 >> 8 = 142.
        // Pixel 1: c = 298 * 34 = 10132: R = (10132 - 11452 + 128) >> 8 = -1192 >> 8 = -5 -> 0,
        // G = (10132 - 2200 + 5824 + 128) >> 8 = 13884 >> 8 = 54,
        // B = (10132 + 11352 + 128) >> 8 = 21612 >> 8 = 84.
        let src = [100, 150, 50, 100];
        let mut rgb = [0u8; 6];
        decode_yuyv_bt601(&src, 2, 1, 4, &mut rgb).unwrap();
        assert_eq!(rgb, [53, 112, 142, 0, 54, 84]);
    }

    #[test]
    fn yuyv_fixed_point_stays_within_one_level_of_the_float_bt601_formula() {
        // The textbook form: R = 1.164(Y-16) + 1.596(V-128), G = 1.164(Y-16) - 0.392(U-128)
        // - 0.813(V-128), B = 1.164(Y-16) + 2.017(U-128), rounded and clamped.
        let float = |y: u8, u: u8, v: u8| {
            let (c, d, e) = (
                f64::from(y) - 16.0,
                f64::from(u) - 128.0,
                f64::from(v) - 128.0,
            );
            [
                1.164 * c + 1.596 * e,
                1.164 * c - 0.392 * d - 0.813 * e,
                1.164 * c + 2.017 * d,
            ]
            .map(|x| x.round().clamp(0.0, 255.0) as i32)
        };
        let levels = (0..=255).step_by(15).map(|x| x as u8);
        for y in levels.clone() {
            for u in levels.clone() {
                for v in levels.clone() {
                    let mut rgb = [0u8; 6];
                    decode_yuyv_bt601(&[y, u, y, v], 2, 1, 4, &mut rgb).unwrap();
                    let expected = float(y, u, v);
                    for channel in 0..3 {
                        let got = i32::from(rgb[channel]);
                        assert!(
                            (got - expected[channel]).abs() <= 1,
                            "YUV ({y}, {u}, {v}) channel {channel}: {got} vs {}",
                            expected[channel]
                        );
                        assert_eq!(rgb[channel], rgb[channel + 3], "same luma, same colour");
                    }
                }
            }
        }
    }

    #[test]
    fn yuyv_skips_row_padding() {
        // 2x2 image with a stride of 6: two padding bytes (0xEE) after each 4-byte row.
        let src = [16, 128, 16, 128, 0xEE, 0xEE, 235, 128, 235, 128, 0xEE, 0xEE];
        let mut rgb = [1u8; 12];
        decode_yuyv_bt601(&src, 2, 2, 6, &mut rgb).unwrap();
        assert_eq!(&rgb[..6], &[0; 6]);
        assert_eq!(&rgb[6..], &[255; 6]);
    }

    #[test]
    fn yuyv_rejects_short_buffers_odd_widths_and_bad_strides() {
        let mut rgb = [0u8; 12];
        let err = decode_yuyv_bt601(&[0; 7], 4, 1, 8, &mut rgb).unwrap_err();
        assert!(matches!(
            err,
            DecodeError::ShortSource {
                got: 7,
                expected: 8,
                ..
            }
        ));
        let mut rgb = [0u8; 9];
        assert_eq!(
            decode_yuyv_bt601(&[0; 6], 3, 1, 6, &mut rgb).unwrap_err(),
            DecodeError::OddWidth(3)
        );
        let mut rgb = [0u8; 12];
        let err = decode_yuyv_bt601(&[0; 16], 4, 1, 6, &mut rgb).unwrap_err();
        assert!(matches!(err, DecodeError::Stride { min: 8, .. }), "{err}");
        let mut rgb = [0u8; 11];
        let err = decode_yuyv_bt601(&[0; 8], 4, 1, 8, &mut rgb).unwrap_err();
        assert!(matches!(err, DecodeError::Destination { expected: 12, .. }));
    }

    #[test]
    fn z16_is_little_endian_millimetres() {
        // 0x04D2 = 1234 mm, 0xFFFF = 65535, 0 = no data, 0x0100 = 256 (not 1: little-endian).
        let src = [0xD2, 0x04, 0xFF, 0xFF, 0x00, 0x00, 0x00, 0x01];
        let mut depth = [7u16; 4];
        decode_z16(&src, 2, 2, 4, 1.0, &mut depth).unwrap();
        assert_eq!(depth, [1234, 65535, 0, 256]);
    }

    #[test]
    fn z16_scales_other_depth_units_and_saturates() {
        // Units of 0.1 mm (the D455's high-accuracy setting): 12345 -> 1234.5 -> 1235 (rounded),
        // 0 stays 0; units of 2.5 mm: 30000 -> 75000 saturates at 65535, 3 -> 7.5 -> 8.
        let src = 12345u16
            .to_le_bytes()
            .into_iter()
            .chain(0u16.to_le_bytes())
            .collect::<Vec<_>>();
        let mut depth = [9u16; 2];
        decode_z16(&src, 2, 1, 4, 0.1, &mut depth).unwrap();
        assert_eq!(depth, [1235, 0]);
        let src = [30000u16.to_le_bytes(), 3u16.to_le_bytes()].concat();
        decode_z16(&src, 2, 1, 4, 2.5, &mut depth).unwrap();
        assert_eq!(depth, [65535, 8]);
    }

    #[test]
    fn z16_skips_row_padding_and_rejects_short_buffers() {
        let src = [1, 0, 0xEE, 0xEE, 2, 0];
        let mut depth = [0u16; 2];
        decode_z16(&src, 1, 2, 4, 1.0, &mut depth).unwrap();
        assert_eq!(depth, [1, 2]);
        let err = decode_z16(&src[..5], 1, 2, 4, 1.0, &mut depth).unwrap_err();
        assert!(err.to_string().contains("holds 5 bytes"), "{err}");
    }

    fn config(colour: &Path, depth: &str) -> V4l2Config {
        V4l2Config {
            colour_device: colour.to_path_buf(),
            depth_device: PathBuf::from(depth),
            ..V4l2Config::default()
        }
    }

    #[test]
    fn a_missing_device_is_an_error_naming_its_path() {
        let config = config(Path::new("/dev/video99"), "/dev/video98");
        let err = V4l2Source::open(&config, None, Arc::new(MonotonicClock::new()))
            .err()
            .expect("no /dev/video99 on a test machine");
        assert!(matches!(err, CameraError::OpenDevice { .. }), "{err}");
        let message = err.to_string();
        assert!(message.contains("/dev/video99"), "{message}");
        assert!(message.contains("V4L2 capture node"), "{message}");
    }

    #[test]
    fn a_file_that_is_not_a_video_node_is_rejected_with_its_path() {
        let file = tempfile::NamedTempFile::new().unwrap();
        let config = config(file.path(), "/dev/null");
        let err = V4l2Source::open(&config, None, Arc::new(MonotonicClock::new()))
            .err()
            .expect("a plain file is no V4L2 device");
        let message = err.to_string();
        assert!(
            message.contains(&file.path().display().to_string()),
            "{message}"
        );
    }
}
