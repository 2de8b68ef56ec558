//! Camera pixel formats to the frame channel's MONO8 (`pixel_format::MONO8`).
//!
//! A real camera delivers its own layout: 8-bit grey, 10-, 12- or 16-bit grey in
//! 16-bit little-endian words, packed YUV 4:2:2 (whose Y bytes are the luminance) or
//! 24-bit RGB. [`PixelFormat::to_mono8`] turns one such image, with the driver's
//! line stride, into a width x height MONO8 frame. Deeper formats keep their 8 most
//! significant bits. Compressed formats (MJPEG, H.264) are not accepted: a locator
//! needs the sensor's values, not a codec's.

use std::mem::MaybeUninit;

use anyhow::{bail, Result};

/// A camera pixel format this crate converts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    /// `GREY`: 8-bit luminance.
    Grey,
    /// `Y10 `: 10-bit luminance in 16-bit little-endian words.
    Y10,
    /// `Y12 `: 12-bit luminance in 16-bit little-endian words.
    Y12,
    /// `Y16 `: 16-bit luminance, little-endian.
    Y16,
    /// `YUYV`: packed 4:2:2, Y0 U Y1 V.
    Yuyv,
    /// `UYVY`: packed 4:2:2, U Y0 V Y1.
    Uyvy,
    /// `RGB3`: 24-bit R, G, B.
    Rgb24,
    /// `BGR3`: 24-bit B, G, R.
    Bgr24,
}

impl PixelFormat {
    /// Every format, in the order a camera is asked for them (the best for locating
    /// first).
    pub const PREFERRED: [PixelFormat; 8] = [
        PixelFormat::Y16,
        PixelFormat::Y12,
        PixelFormat::Y10,
        PixelFormat::Grey,
        PixelFormat::Yuyv,
        PixelFormat::Uyvy,
        PixelFormat::Rgb24,
        PixelFormat::Bgr24,
    ];

    /// The V4L2 four-character code.
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            PixelFormat::Grey => *b"GREY",
            PixelFormat::Y10 => *b"Y10 ",
            PixelFormat::Y12 => *b"Y12 ",
            PixelFormat::Y16 => *b"Y16 ",
            PixelFormat::Yuyv => *b"YUYV",
            PixelFormat::Uyvy => *b"UYVY",
            PixelFormat::Rgb24 => *b"RGB3",
            PixelFormat::Bgr24 => *b"BGR3",
        }
    }

    /// The format of a four-character code, if it is one of these.
    pub fn from_fourcc(code: [u8; 4]) -> Option<Self> {
        Self::PREFERRED.into_iter().find(|f| f.fourcc() == code)
    }

    /// Bytes per pixel (4:2:2 formats: two per pixel on average, four per pair).
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Grey => 1,
            PixelFormat::Y10 | PixelFormat::Y12 | PixelFormat::Y16 => 2,
            PixelFormat::Yuyv | PixelFormat::Uyvy => 2,
            PixelFormat::Rgb24 | PixelFormat::Bgr24 => 3,
        }
    }

    /// Convert `src` (`height` lines of `stride` bytes; the last may be just the
    /// pixels) into `out`, `width * height` MONO8 pixels, writing each once. Errors
    /// when the stride is shorter than a line of pixels, the buffer shorter than the
    /// image, or a 4:2:2 image has an odd width.
    pub fn to_mono8(
        self,
        src: &[u8],
        (width, height): (usize, usize),
        stride: usize,
        out: &mut [MaybeUninit<u8>],
    ) -> Result<()> {
        let line = width * self.bytes_per_pixel();
        let name = String::from_utf8_lossy(&self.fourcc())
            .trim_end()
            .to_owned();
        if stride < line {
            bail!("{name} frame of width {width}: line stride {stride} bytes is less than the {line} bytes of a line");
        }
        if height > 0 && src.len() < stride * (height - 1) + line {
            bail!(
                "{name} frame of {width} x {height}: {} bytes, fewer than the {} its lines need",
                src.len(),
                stride * (height - 1) + line
            );
        }
        if matches!(self, PixelFormat::Yuyv | PixelFormat::Uyvy) && width % 2 == 1 {
            bail!("{name} frame of odd width {width}: 4:2:2 pixels come in pairs");
        }
        if out.len() < width * height {
            bail!(
                "output buffer of {} bytes for a {width} x {height} frame",
                out.len()
            );
        }
        for row in 0..height {
            let s = &src[row * stride..row * stride + line];
            let o = &mut out[row * width..(row + 1) * width];
            match self {
                PixelFormat::Grey => copy_into(s, o),
                PixelFormat::Y10 => words(s, o, 2),
                PixelFormat::Y12 => words(s, o, 4),
                PixelFormat::Y16 => words(s, o, 8),
                PixelFormat::Yuyv => every_other(s, o, 0),
                PixelFormat::Uyvy => every_other(s, o, 1),
                PixelFormat::Rgb24 => luma(s, o, [0, 1, 2]),
                PixelFormat::Bgr24 => luma(s, o, [2, 1, 0]),
            }
        }
        Ok(())
    }
}

/// Copy `src` into the first `src.len()` bytes of `out`.
pub fn copy_into(src: &[u8], out: &mut [MaybeUninit<u8>]) {
    for (o, &v) in out.iter_mut().zip(src) {
        o.write(v);
    }
}

/// 16-bit little-endian words, shifted right by `shift` and saturated to 8 bits.
fn words(s: &[u8], o: &mut [MaybeUninit<u8>], shift: u32) {
    for (o, w) in o.iter_mut().zip(s.chunks_exact(2)) {
        let v = u16::from_le_bytes([w[0], w[1]]) >> shift;
        o.write(v.min(255) as u8);
    }
}

/// Every other byte, from `first`: the Y bytes of a 4:2:2 line.
fn every_other(s: &[u8], o: &mut [MaybeUninit<u8>], first: usize) {
    for (o, p) in o.iter_mut().zip(s.chunks_exact(2)) {
        o.write(p[first]);
    }
}

/// Rec. 601 luma of 24-bit pixels whose R, G, B bytes are at `idx`, rounded.
fn luma(s: &[u8], o: &mut [MaybeUninit<u8>], idx: [usize; 3]) {
    for (o, p) in o.iter_mut().zip(s.chunks_exact(3)) {
        let (r, g, b) = (p[idx[0]] as u32, p[idx[1]] as u32, p[idx[2]] as u32);
        // 0.299, 0.587, 0.114 in thousandths (they sum to 1000: white stays 255).
        o.write(((299 * r + 587 * g + 114 * b + 500) / 1000) as u8);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn convert(f: PixelFormat, src: &[u8], size: (usize, usize), stride: usize) -> Vec<u8> {
        let mut out = vec![MaybeUninit::new(0xEE); size.0 * size.1];
        f.to_mono8(src, size, stride, &mut out).unwrap();
        // SAFETY: initialised above.
        out.into_iter()
            .map(|v| unsafe { v.assume_init() })
            .collect()
    }

    #[test]
    fn grey_lines_are_copied_without_their_padding() {
        // 3 x 2, stride 5: two bytes of padding per line, the last line short.
        let src = [1, 2, 3, 99, 99, 4, 5, 6];
        assert_eq!(
            convert(PixelFormat::Grey, &src, (3, 2), 5),
            [1, 2, 3, 4, 5, 6]
        );
    }

    #[test]
    fn deep_grey_keeps_its_eight_most_significant_bits() {
        // One pixel each of full scale, half scale and 1 LSB above the 8-bit step.
        let px = |v: u16| v.to_le_bytes();
        let y16: Vec<u8> = [0xFFFF, 0x8000, 0x0100 + 0x00FF]
            .iter()
            .flat_map(|&v| px(v))
            .collect();
        assert_eq!(convert(PixelFormat::Y16, &y16, (3, 1), 6), [255, 128, 1]);
        let y12: Vec<u8> = [4095u16, 2048, 15].iter().flat_map(|&v| px(v)).collect();
        assert_eq!(convert(PixelFormat::Y12, &y12, (3, 1), 6), [255, 128, 0]);
        let y10: Vec<u8> = [1023u16, 512, 4].iter().flat_map(|&v| px(v)).collect();
        assert_eq!(convert(PixelFormat::Y10, &y10, (3, 1), 6), [255, 128, 1]);
        // A word out of a 10-bit range saturates instead of wrapping.
        assert_eq!(convert(PixelFormat::Y10, &px(0xFFFF), (1, 1), 2), [255]);
    }

    #[test]
    fn yuv_422_gives_its_y_bytes() {
        let yuyv = [10, 128, 20, 128, 30, 64, 40, 192];
        assert_eq!(
            convert(PixelFormat::Yuyv, &yuyv, (4, 1), 8),
            [10, 20, 30, 40]
        );
        let uyvy = [128, 10, 128, 20, 64, 30, 192, 40];
        assert_eq!(
            convert(PixelFormat::Uyvy, &uyvy, (4, 1), 8),
            [10, 20, 30, 40]
        );
        let e = PixelFormat::Yuyv
            .to_mono8(&yuyv, (3, 1), 8, &mut [MaybeUninit::new(0); 3])
            .unwrap_err();
        assert!(e.to_string().contains("odd width 3"), "{e}");
    }

    #[test]
    fn rgb_gives_rec_601_luma_with_white_and_black_kept() {
        let rgb = [255, 255, 255, 0, 0, 0, 255, 0, 0, 0, 255, 0, 0, 0, 255];
        let y = convert(PixelFormat::Rgb24, &rgb, (5, 1), 15);
        // Each channel alone at 255: 0.299, 0.587, 0.114 of 255, rounded.
        assert_eq!(y, [255, 0, 76, 150, 29]);
        let bgr: Vec<u8> = rgb.chunks(3).flat_map(|p| [p[2], p[1], p[0]]).collect();
        assert_eq!(convert(PixelFormat::Bgr24, &bgr, (5, 1), 15), y);
    }

    #[test]
    fn short_buffers_and_strides_are_errors_that_name_the_format() {
        let mut out = [MaybeUninit::new(0); 8];
        let e = PixelFormat::Y16
            .to_mono8(&[0; 16], (4, 2), 6, &mut out)
            .unwrap_err();
        assert!(
            e.to_string()
                .contains("Y16 frame of width 4: line stride 6"),
            "{e}"
        );
        let e = PixelFormat::Grey
            .to_mono8(&[0; 7], (4, 2), 4, &mut out)
            .unwrap_err();
        assert!(e.to_string().contains("7 bytes, fewer than the 8"), "{e}");
    }

    #[test]
    fn fourcc_codes_round_trip_and_compressed_ones_are_unknown() {
        for f in PixelFormat::PREFERRED {
            assert_eq!(PixelFormat::from_fourcc(f.fourcc()), Some(f));
        }
        assert_eq!(PixelFormat::from_fourcc(*b"MJPG"), None);
        assert_eq!(PixelFormat::from_fourcc(*b"H264"), None);
    }
}
