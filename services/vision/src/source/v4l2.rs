//! A Video4Linux2 camera (`camera.device = "/dev/videoN"`), through the `v4l` crate:
//! memory-mapped streaming, the raw format best for locating that the device offers
//! (16-, 12-, 10- or 8-bit grey, then YUV 4:2:2, then RGB), converted to MONO8 by
//! [`super::convert`].
//!
//! The device must deliver the launch file's `camera.width` x `camera.height`; the
//! frame rate is the device's own (set it with `v4l2-ctl`, docs/deploy.md). A real
//! camera runs on the wall clock only: `run.clock = "realtime"`.

use std::mem::MaybeUninit;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context, Result};
use pixelstage_interfaces::launch::{ClockMode, Launch};
use v4l::buffer::Type;
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, Format, FourCC};

use super::convert::PixelFormat;
use super::{Captured, Exposure, FrameSource};

/// Buffers the driver fills in turn.
const BUFFERS: u32 = 4;

/// An open, streaming V4L2 capture device.
pub struct V4l2Source {
    path: PathBuf,
    format: PixelFormat,
    size: (usize, usize),
    stride: usize,
    stream: Stream<'static>,
    /// Kept open for the stream's lifetime.
    _device: Device,
}

impl V4l2Source {
    /// Open `path`, agree the launch file's frame size and a raw format, and start
    /// streaming. Every error names the device and what it offers.
    pub fn open(path: &Path, l: &Launch) -> Result<Self> {
        let at = || format!("camera.device = {}", path.display());
        if l.run.clock != ClockMode::Realtime {
            bail!(
                "{}: a real camera runs on the wall clock; set run.clock = \"realtime\"",
                at()
            );
        }
        let dev = match Device::with_path(path) {
            Ok(d) => d,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => bail!(
                "{}: no such device: no Video4Linux2 camera is attached there (`ls /dev/video*` lists the devices this machine has)",
                at()
            ),
            Err(e) => return Err(e).with_context(|| format!("{}: cannot open it", at())),
        };
        let caps = dev
            .query_caps()
            .with_context(|| format!("{}: not a Video4Linux2 device", at()))?;
        if !caps
            .capabilities
            .contains(v4l::capability::Flags::VIDEO_CAPTURE)
        {
            bail!(
                "{}: {} ({}) cannot capture video",
                at(),
                caps.card,
                caps.driver
            );
        }
        let offered: Vec<[u8; 4]> = dev
            .enum_formats()
            .with_context(|| format!("{}: cannot list its formats", at()))?
            .into_iter()
            .map(|d| d.fourcc.repr)
            .collect();
        let names = || {
            offered
                .iter()
                .map(|c| String::from_utf8_lossy(c).trim_end().to_owned())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let Some(format) = PixelFormat::PREFERRED
            .into_iter()
            .find(|f| offered.contains(&f.fourcc()))
        else {
            bail!(
                "{}: it offers only {} ; pixelstage needs a raw format (GREY, Y10, Y12, Y16, YUYV, UYVY, RGB3 or BGR3), not a compressed one",
                at(),
                names()
            );
        };
        let (w, h) = (l.camera.width, l.camera.height);
        let got = dev
            .set_format(&Format::new(w, h, FourCC::new(&format.fourcc())))
            .with_context(|| format!("{}: cannot set its format", at()))?;
        if (got.width, got.height) != (w, h) || got.fourcc.repr != format.fourcc() {
            bail!(
                "{}: asked for {w} x {h} {:?}, it gives {} x {} {}: set camera.width and camera.height to a size it offers",
                at(),
                format,
                got.width,
                got.height,
                got.fourcc
            );
        }
        let mut stream = Stream::with_buffers(&dev, Type::VideoCapture, BUFFERS)
            .with_context(|| format!("{}: cannot start streaming", at()))?;
        // A frame that does not come within ten frame periods (at least 1 s) is an
        // error, not a hang.
        stream.set_timeout(Duration::from_secs_f64(
            (10.0 * l.camera.frame_period_ms / 1e3).max(1.0),
        ));
        tracing::info!(
            device = %path.display(),
            card = %caps.card,
            format = ?format,
            width = w,
            height = h,
            "camera streaming"
        );
        Ok(Self {
            path: path.to_owned(),
            format,
            size: (w as usize, h as usize),
            stride: got.stride as usize,
            stream,
            _device: dev,
        })
    }
}

impl FrameSource for V4l2Source {
    fn kind(&self) -> &'static str {
        "v4l2"
    }

    fn size(&self) -> (usize, usize) {
        self.size
    }

    fn capture(&mut self, x: &Exposure<'_>, out: &mut [MaybeUninit<u8>]) -> Result<Captured> {
        let (buf, meta) = self
            .stream
            .next()
            .with_context(|| format!("camera.device = {}: no frame", self.path.display()))?;
        // Drivers that leave bytesused at 0 fill the whole buffer.
        let used = match meta.bytesused as usize {
            0 => buf.len(),
            n => n.min(buf.len()),
        };
        self.format
            .to_mono8(&buf[..used], self.size, self.stride, out)
            .with_context(|| format!("camera.device = {}", self.path.display()))?;
        Ok(Captured::Frame {
            t_end_ns: x.now_ns,
            display_um: (x.display.target_x_um, x.display.target_y_um),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn realtime() -> Launch {
        let mut l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        l.run.clock = ClockMode::Realtime;
        l
    }

    fn open_err(path: &str, l: &Launch) -> String {
        match V4l2Source::open(Path::new(path), l) {
            Ok(_) => panic!("{path} opened as a camera"),
            Err(e) => format!("{e:#}"),
        }
    }

    #[test]
    fn no_device_a_file_that_is_not_one_and_lockstep_are_each_named() {
        let e = open_err("/dev/video-pixelstage-absent", &realtime());
        assert!(
            e.contains("camera.device = /dev/video-pixelstage-absent: no such device"),
            "{e}"
        );
        // A character device that is not a V4L2 one: the capability query fails.
        let e = open_err("/dev/null", &realtime());
        assert!(
            e.contains("camera.device = /dev/null: not a Video4Linux2 device"),
            "{e}"
        );
        let e = open_err(
            "/dev/null",
            &Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap(),
        );
        assert!(e.contains("set run.clock = \"realtime\""), "{e}");
    }
}
