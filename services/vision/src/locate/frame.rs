//! A grayscale frame of any bit depth, as the generic locator reads it.

/// Largest frame the generic locator takes, px (about 11585 x 11585): 256 MiB of
/// 16-bit pixels. Larger frames get a status, not an allocation.
pub const MAX_PIXELS: usize = 1 << 27;

/// Smallest side of a frame that can hold a target, px.
pub const MIN_SIDE: usize = 24;

/// An owned grayscale frame: 8-bit frames are widened, 16-bit kept whole.
#[derive(Debug, Clone)]
pub struct Frame {
    px: Vec<u16>,
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Bits per pixel of the source (8 or 16).
    pub bits: u8,
}

impl Frame {
    /// An 8-bit frame (row-major, `stride` bytes per row); None if `data` is too
    /// short for the shape.
    pub fn from_u8(data: &[u8], width: usize, height: usize, stride: usize) -> Option<Self> {
        if width == 0 || height == 0 || stride < width {
            return None;
        }
        if data.len() < stride * (height - 1) + width {
            return None;
        }
        let mut px = Vec::with_capacity(width * height);
        for y in 0..height {
            px.extend(
                data[y * stride..y * stride + width]
                    .iter()
                    .map(|&v| v as u16),
            );
        }
        Some(Self {
            px,
            width,
            height,
            bits: 8,
        })
    }

    /// A 16-bit frame, row-major; None if `data` does not hold `width x height`.
    pub fn from_u16(data: Vec<u16>, width: usize, height: usize) -> Option<Self> {
        (width > 0 && height > 0 && data.len() == width * height).then_some(Self {
            px: data,
            width,
            height,
            bits: 16,
        })
    }

    /// Pixel (x, y), DN.
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f64 {
        self.px[y * self.width + x] as f64
    }

    /// Row `y`'s pixels, DN, as stored.
    #[inline]
    pub fn row(&self, y: usize) -> &[u16] {
        &self.px[y * self.width..(y + 1) * self.width]
    }

    /// Largest value a pixel can take, DN.
    pub fn full_scale(&self) -> f64 {
        if self.bits == 8 {
            255.0
        } else {
            65535.0
        }
    }

    /// Bilinear interpolation at (x, y), px; None outside the frame.
    #[inline]
    pub fn bilinear(&self, x: f64, y: f64) -> Option<f64> {
        if !(x >= 0.0 && y >= 0.0) {
            return None;
        }
        // x, y >= 0: truncation is the floor (and no libm call).
        let (x0, y0) = (x as usize, y as usize);
        if x0 + 1 >= self.width || y0 + 1 >= self.height {
            return None;
        }
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let i = y0 * self.width + x0;
        let p = |k: usize| self.px[k] as f64;
        let top = p(i) + fx * (p(i + 1) - p(i));
        let bot = p(i + self.width) + fx * (p(i + self.width + 1) - p(i + self.width));
        Some(top + fy * (bot - top))
    }

    /// The frame binned by `k` x `k` (means, partial bins at the right and bottom
    /// dropped): (values, width, height).
    pub fn binned(&self, k: usize) -> (Vec<f32>, usize, usize) {
        self.binned_visiting(k, |_, _| {})
    }

    /// [`Self::binned`], handing every row `(y, pixels)` to `visit` in order as it
    /// is read (so that other statistics of the frame cost no second pass over it).
    pub fn binned_visiting(
        &self,
        k: usize,
        mut visit: impl FnMut(usize, &[u16]),
    ) -> (Vec<f32>, usize, usize) {
        let k = k.max(1);
        let (bw, bh) = ((self.width / k).max(1), (self.height / k).max(1));
        let (kx, ky) = (k.min(self.width), k.min(self.height));
        let mut out = vec![0f32; bw * bh];
        // Column sums over a bin's rows first (u32: ky <= MAX_PIXELS / MIN_SIDE /
        // 160 rows of 16 bits cannot overflow), one vectorised add per row; then
        // the kx columns of each bin.
        let mut col = vec![0u32; bw * kx];
        // A product, not a division, per bin (exact when kx ky is a power of two).
        let inv = 1.0 / (kx * ky) as f32;
        // Whether a bin's sum fits an i32 (bins up to 181 x 181 px).
        let small = (kx * ky) as u64 * u16::MAX as u64 <= i32::MAX as u64;
        let mut sums = vec![0i32; if small { bw } else { 0 }];
        for by in 0..bh {
            col.iter_mut().for_each(|a| *a = 0);
            for y in by * ky..(by + 1) * ky {
                let row = &self.px[y * self.width..(y + 1) * self.width];
                for (a, &v) in col.iter_mut().zip(row) {
                    *a += v as u32;
                }
                visit(y, row);
            }
            let out = &mut out[by * bw..(by + 1) * bw];
            if small {
                // Bin sums in i32, then converted eight at a time.
                for (t, chunk) in sums.iter_mut().zip(col.chunks_exact(kx)) {
                    *t = chunk.iter().sum::<u32>() as i32;
                }
                for (o, &t) in out.iter_mut().zip(&sums) {
                    *o = t as f32 * inv;
                }
            } else {
                for (o, chunk) in out.iter_mut().zip(col.chunks_exact(kx)) {
                    // Below 2^63: through i64, the same value as from u64.
                    *o = chunk.iter().map(|&v| v as u64).sum::<u64>() as i64 as f32 * inv;
                }
            }
        }
        for y in bh * ky..self.height {
            visit(y, &self.px[y * self.width..(y + 1) * self.width]);
        }
        (out, bw, bh)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_and_interpolates() {
        let data: Vec<u8> = (0..64).map(|i| (i % 8) as u8 * 10).collect();
        let f = Frame::from_u8(&data, 8, 8, 8).unwrap();
        let (b, w, h) = f.binned(2);
        assert_eq!((w, h), (4, 4));
        assert_eq!(b[0], 5.0);
        assert_eq!(b[3], 65.0);
        assert_eq!(f.bilinear(2.5, 3.0), Some(25.0));
        assert_eq!(f.bilinear(7.5, 0.0), None);
        assert!(Frame::from_u8(&data, 9, 8, 9).is_none());
        assert!(Frame::from_u16(vec![0; 3], 2, 2).is_none());
    }

    #[test]
    fn bins_of_any_size_are_means_and_every_row_is_visited_once_in_order() {
        let (w, h) = (29, 23);
        let data: Vec<u16> = (0..w * h).map(|i| (i * 7919 % 65536) as u16).collect();
        let f = Frame::from_u16(data, w, h).unwrap();
        let mut rows = Vec::new();
        let (b, bw, bh) = f.binned_visiting(3, |y, row| {
            assert_eq!(row, f.row(y));
            rows.push(y);
        });
        assert_eq!(rows, (0..h).collect::<Vec<_>>());
        assert_eq!((bw, bh), (9, 7));
        for by in 0..bh {
            for bx in 0..bw {
                let mut sum = 0.0;
                for y in 3 * by..3 * by + 3 {
                    for x in 3 * bx..3 * bx + 3 {
                        sum += f.at(x, y);
                    }
                }
                let mean = sum / 9.0;
                let got = b[by * bw + bx] as f64;
                assert!((got - mean).abs() <= 1e-6 * mean.max(1.0), "{got} {mean}");
            }
        }
        // A bin whose sum overflows an i32 (200 x 200 px at full scale).
        let f = Frame::from_u16(vec![u16::MAX; 400 * 200], 400, 200).unwrap();
        assert_eq!(f.binned(200), (vec![65535.0; 2], 2, 1));
    }
}
