//! Recorded frames: grayscale PNG files as 8-bit pixels.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _, Result};

use crate::locate::frame::{Frame, MAX_PIXELS};

/// Read a grayscale PNG as 8 bits (16-bit frames keep their top 8 bits); returns the
/// pixels, width, height and the file's bit depth.
pub fn read_gray(path: &Path) -> Result<(Vec<u8>, usize, usize, u8)> {
    let reader = image::ImageReader::open(path)
        .context("cannot open")?
        .with_guessed_format()
        .context("cannot read")?;
    if reader.format() != Some(image::ImageFormat::Png) {
        bail!("not a PNG file");
    }
    let img = reader.decode().context("cannot decode the PNG")?;
    use image::DynamicImage as D;
    let (bits, gray) = match img {
        D::ImageLuma8(g) => (8, g),
        D::ImageLuma16(g) => {
            let (w, h) = g.dimensions();
            let data: Vec<u8> = g.into_raw().into_iter().map(|v| (v >> 8) as u8).collect();
            (
                16,
                image::GrayImage::from_raw(w, h, data).context("16-bit frame")?,
            )
        }
        other => bail!(
            "unsupported colour type {:?}: 8- or 16-bit grayscale only",
            other.color()
        ),
    };
    let (w, h) = gray.dimensions();
    Ok((gray.into_raw(), w as usize, h as usize, bits))
}

/// Read a grayscale PNG whole as a [`Frame`] (16-bit frames keep all 16 bits). The
/// size is checked from the header before any pixel is decoded: frames of more than
/// [`MAX_PIXELS`] are refused, not allocated.
pub fn read_frame(path: &Path) -> Result<Frame> {
    let open = || -> Result<image::ImageReader<std::io::BufReader<std::fs::File>>> {
        let r = image::ImageReader::open(path)
            .context("cannot open")?
            .with_guessed_format()
            .context("cannot read")?;
        if r.format() != Some(image::ImageFormat::Png) {
            bail!("not a PNG file");
        }
        Ok(r)
    };
    let (w, h) = open()?
        .into_dimensions()
        .context("cannot read the PNG header")?;
    let (w, h) = (w as usize, h as usize);
    if w == 0 || h == 0 {
        bail!("the frame is {w} x {h} px: empty");
    }
    if w.saturating_mul(h) > MAX_PIXELS {
        bail!("the frame is {w} x {h} px, more than the {MAX_PIXELS} px the locator takes");
    }
    let mut reader = open()?;
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(4 * MAX_PIXELS as u64);
    reader.limits(limits);
    let img = reader.decode().context("cannot decode the PNG")?;
    use image::DynamicImage as D;
    match img {
        D::ImageLuma8(g) => Frame::from_u8(g.as_raw(), w, h, w).context("8-bit frame"),
        D::ImageLuma16(g) => Frame::from_u16(g.into_raw(), w, h).context("16-bit frame"),
        other => bail!(
            "unsupported colour type {:?}: 8- or 16-bit grayscale only",
            other.color()
        ),
    }
}

/// Most frames `[camera] replay` holds.
pub const MAX_REPLAY_FRAMES: usize = 100_000;
/// Most bytes of frames `[camera] replay` holds.
pub const MAX_REPLAY_BYTES: usize = 1 << 30;

/// Every PNG of folder `dir`, in name order, each `width` x `height`: a recording to
/// replay, at most [`MAX_REPLAY_FRAMES`] frames and [`MAX_REPLAY_BYTES`]. Errors name
/// the folder or the file.
pub fn read_recording(dir: &Path, width: usize, height: usize) -> Result<Vec<Vec<u8>>> {
    let rd = std::fs::read_dir(dir)
        .with_context(|| format!("camera.replay = {}: cannot read the folder", dir.display()))?;
    // The frames are held in memory for the run: their number and total size are
    // bounded before any is read.
    let most = (MAX_REPLAY_BYTES / (width * height).max(1)).min(MAX_REPLAY_FRAMES);
    let mut files: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| e.eq_ignore_ascii_case("png"))
        })
        .take(most + 1)
        .collect();
    if files.len() > most {
        bail!(
            "camera.replay = {}: more than {most} frames of {width} x {height} (a replay holds at most {MAX_REPLAY_FRAMES} frames and {} MB in memory)",
            dir.display(),
            MAX_REPLAY_BYTES >> 20
        );
    }
    files.sort();
    if files.is_empty() {
        bail!("camera.replay = {}: no .png file in it", dir.display());
    }
    let mut frames = Vec::with_capacity(files.len());
    for f in &files {
        let (px, w, h, _) = read_gray(f).with_context(|| format!("{}", f.display()))?;
        if (w, h) != (width, height) {
            bail!(
                "{}: {w} x {h} pixels, but the camera is {width} x {height} (camera.width, camera.height)",
                f.display()
            );
        }
        frames.push(px);
    }
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_replay_folder_of_too_many_frames_is_refused_before_reading() {
        let dir = std::env::temp_dir().join(format!("pxs-replay-cap-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        // 4096 x 4096 frames: 64 fit in the 1 GiB cap. 65 files that are not PNGs at
        // all: refused by their count, before any is decoded.
        let (w, h) = (4096, 4096);
        let most = MAX_REPLAY_BYTES / (w * h);
        assert_eq!(most, 64);
        for i in 0..=most {
            std::fs::write(dir.join(format!("{i:05}.png")), b"not a png").unwrap();
        }
        let e = format!("{:#}", read_recording(&dir, w, h).unwrap_err());
        assert!(e.contains("more than 64 frames of 4096 x 4096"), "{e}");
        // One fewer: within the cap, so the files are read, and the first refused.
        std::fs::remove_file(dir.join("00064.png")).unwrap();
        let e = format!("{:#}", read_recording(&dir, w, h).unwrap_err());
        assert!(e.contains("00000.png"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
