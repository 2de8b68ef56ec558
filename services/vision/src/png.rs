//! Recorded frames: grayscale PNG files as 8-bit pixels.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _, Result};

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

/// Every PNG of folder `dir`, in name order, each `width` x `height`: a recording to
/// replay. Errors name the folder or the file.
pub fn read_recording(dir: &Path, width: usize, height: usize) -> Result<Vec<Vec<u8>>> {
    let rd = std::fs::read_dir(dir)
        .with_context(|| format!("camera.replay = {}: cannot read the folder", dir.display()))?;
    let mut files: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| e.eq_ignore_ascii_case("png"))
        })
        .collect();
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
