//! A headless PNG contact sheet: key frames of the sequence rendered by a small software
//! rasteriser (perspective camera from the person's side, z-buffer, Lambert shading of flat
//! triangles, 2×2 supersampling), tiled in a grid. Under each tile a bar shows where the frame
//! lies in the sequence: orange in the grasp phase, blue in manipulation.

use std::io::Write;
use std::path::Path;

use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::npy::atomic_write;
use nalgebra::{Point3, Vector3};

use crate::decode::Decoded;
use crate::error::{Error, Result};

/// Contact-sheet settings.
///
/// # Example
/// ```
/// let s = flowhoi_export::sheet::SheetConfig::default();
/// assert_eq!((s.columns, s.tile), (4, 320));
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct SheetConfig {
    /// Tiles per row.
    pub columns: usize,
    /// Tile side, pixels.
    pub tile: usize,
    /// Frames to show; empty picks 8 spread over the sequence, the transition among them.
    pub frames: Vec<usize>,
    /// The transition frame (the end of the grasp phase).
    pub transition: usize,
}

impl Default for SheetConfig {
    fn default() -> Self {
        SheetConfig {
            columns: 4,
            tile: 320,
            frames: Vec::new(),
            transition: 49,
        }
    }
}

/// An RGB image.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// `width × height × 3` bytes, row-major.
    pub rgb: Vec<u8>,
}

pub(crate) struct Camera {
    eye: Vector3<f32>,
    right: Vector3<f32>,
    up: Vector3<f32>,
    fwd: Vector3<f32>,
    focal: f32,
}

impl Camera {
    /// Looks at the centre of `points` from the person's side (−y), raised, with all of them in
    /// view.
    pub(crate) fn framing(points: &[Point3<f32>]) -> Camera {
        let (mut lo, mut hi) = (
            Vector3::repeat(f32::INFINITY),
            Vector3::repeat(f32::NEG_INFINITY),
        );
        for p in points {
            lo = lo.inf(&p.coords);
            hi = hi.sup(&p.coords);
        }
        let centre = (lo + hi) / 2.0;
        let radius = ((hi - lo).norm() / 2.0).max(0.05);
        let fwd = Vector3::new(0.25, 1.0, -0.7).normalize();
        let fov = 35f32.to_radians();
        let dist = radius / (fov / 2.0).sin() * 0.9;
        let right = fwd.cross(&Vector3::z()).normalize();
        let up = right.cross(&fwd);
        Camera {
            eye: centre - fwd * dist,
            right,
            up,
            fwd,
            focal: 1.0 / (fov / 2.0).tan(),
        }
    }

    /// Screen position (pixels) and depth.
    fn project(&self, p: &Point3<f32>, size: f32) -> Option<(f32, f32, f32)> {
        let d = p.coords - self.eye;
        let z = d.dot(&self.fwd);
        if z <= 1e-3 {
            return None;
        }
        let x = d.dot(&self.right) / z * self.focal;
        let y = d.dot(&self.up) / z * self.focal;
        Some(((x + 1.0) * 0.5 * size, (1.0 - y) * 0.5 * size, z))
    }
}

pub(crate) struct Canvas {
    size: usize,
    rgb: Vec<f32>,
    depth: Vec<f32>,
}

impl Canvas {
    pub(crate) fn new(size: usize) -> Canvas {
        let mut rgb = vec![0.0; size * size * 3];
        for y in 0..size {
            let g = 0.97 - 0.12 * y as f32 / size as f32;
            for x in 0..size {
                rgb[(y * size + x) * 3..(y * size + x) * 3 + 3].copy_from_slice(&[g, g, g * 1.01]);
            }
        }
        Canvas {
            size,
            rgb,
            depth: vec![f32::INFINITY; size * size],
        }
    }

    pub(crate) fn mesh(
        &mut self,
        cam: &Camera,
        v: &[Point3<f32>],
        faces: &[[u32; 3]],
        colour: [f32; 3],
    ) {
        let s = self.size as f32;
        let light = (-cam.fwd + cam.up * 0.6 + cam.right * 0.3).normalize();
        let proj: Vec<Option<(f32, f32, f32)>> = v.iter().map(|p| cam.project(p, s)).collect();
        for f in faces {
            let [a, b, c] = [f[0] as usize, f[1] as usize, f[2] as usize];
            let (Some(pa), Some(pb), Some(pc)) = (proj[a], proj[b], proj[c]) else {
                continue;
            };
            let n = (v[b] - v[a]).cross(&(v[c] - v[a]));
            let len = n.norm();
            if len < 1e-12 {
                continue;
            }
            let shade = 0.35 + 0.65 * (n / len).dot(&light).abs();
            let col = [colour[0] * shade, colour[1] * shade, colour[2] * shade];
            let area = (pb.0 - pa.0) * (pc.1 - pa.1) - (pb.1 - pa.1) * (pc.0 - pa.0);
            if area.abs() < 1e-9 {
                continue;
            }
            let x0 = pa.0.min(pb.0).min(pc.0).floor().max(0.0) as usize;
            let x1 = (pa.0.max(pb.0).max(pc.0).ceil() as usize).min(self.size.saturating_sub(1));
            let y0 = pa.1.min(pb.1).min(pc.1).floor().max(0.0) as usize;
            let y1 = (pa.1.max(pb.1).max(pc.1).ceil() as usize).min(self.size.saturating_sub(1));
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                    let w0 = ((pb.0 - px) * (pc.1 - py) - (pb.1 - py) * (pc.0 - px)) / area;
                    let w1 = ((pc.0 - px) * (pa.1 - py) - (pc.1 - py) * (pa.0 - px)) / area;
                    let w2 = 1.0 - w0 - w1;
                    if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                        continue;
                    }
                    let z = w0 * pa.2 + w1 * pb.2 + w2 * pc.2;
                    let i = y * self.size + x;
                    if z < self.depth[i] {
                        self.depth[i] = z;
                        self.rgb[i * 3..i * 3 + 3].copy_from_slice(&col);
                    }
                }
            }
        }
    }

    /// Downsampled 2×2 to `size / 2`.
    pub(crate) fn downsample(&self) -> Vec<u8> {
        let h = self.size / 2;
        let mut out = vec![0u8; h * h * 3];
        for y in 0..h {
            for x in 0..h {
                for c in 0..3 {
                    let mut acc = 0.0;
                    for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                        acc += self.rgb[((2 * y + dy) * self.size + 2 * x + dx) * 3 + c];
                    }
                    out[(y * h + x) * 3 + c] = (acc / 4.0 * 255.0).round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        out
    }
}

/// The key frames a sheet shows: `config.frames`, or 8 spread over the sequence with the
/// transition among them.
pub fn key_frames(frames: usize, config: &SheetConfig) -> Vec<usize> {
    if !config.frames.is_empty() {
        return config
            .frames
            .iter()
            .copied()
            .filter(|&t| t < frames)
            .collect();
    }
    let last = frames.saturating_sub(1);
    let tg = config.transition.min(last);
    let mut k: Vec<usize> = vec![0, tg / 2, tg];
    for i in 1..=5 {
        k.push(tg + (last - tg) * i / 5);
    }
    k.dedup();
    k
}

/// Renders the contact sheet.
///
/// # Errors
/// [`Error::Input`] for an empty sequence or zero-sized tiles.
pub fn render_sheet(
    decoded: &Decoded,
    faces: [&[[u32; 3]]; 2],
    object: &ObjectMesh,
    config: &SheetConfig,
) -> Result<Image> {
    if decoded.frames == 0 || config.tile < 8 || config.columns == 0 {
        return Err(Error::Input(
            "an empty sequence or a zero-sized sheet".into(),
        ));
    }
    let keys = key_frames(decoded.frames, config);
    let mut all: Vec<Point3<f32>> = Vec::new();
    for &t in &keys {
        all.extend(decoded.object_vertices(object, t));
        for h in &decoded.hands {
            all.extend(h.joints[t].iter().copied());
        }
    }
    let cam = Camera::framing(&all);
    let tile = config.tile;
    let cols = config.columns.min(keys.len()).max(1);
    let rows = keys.len().div_ceil(cols);
    let bar = 6;
    let (w, h) = (cols * tile, rows * (tile + bar));
    let mut rgb = vec![255u8; w * h * 3];
    for (k, &t) in keys.iter().enumerate() {
        let mut c = Canvas::new(tile * 2);
        c.mesh(
            &cam,
            &decoded.object_vertices(object, t),
            object.faces(),
            [0.25, 0.5, 0.85],
        );
        for (hand, (track, f)) in decoded.hands.iter().zip(faces).enumerate() {
            let colour = if hand == 0 {
                [0.93, 0.72, 0.6]
            } else {
                [0.85, 0.6, 0.48]
            };
            c.mesh(&cam, &track.vertices[t], f, colour);
        }
        let img = c.downsample();
        let (ox, oy) = ((k % cols) * tile, (k / cols) * (tile + bar));
        for y in 0..tile {
            let dst = ((oy + y) * w + ox) * 3;
            rgb[dst..dst + tile * 3].copy_from_slice(&img[y * tile * 3..(y + 1) * tile * 3]);
        }
        // The timeline bar.
        let filled = ((t + 1) * tile).div_ceil(decoded.frames.max(1));
        let colour: [u8; 3] = if t <= config.transition {
            [235, 140, 40]
        } else {
            [50, 110, 200]
        };
        for y in tile..tile + bar - 1 {
            for x in 0..tile {
                let i = ((oy + y) * w + ox + x) * 3;
                let col = if x < filled { colour } else { [220, 220, 220] };
                rgb[i..i + 3].copy_from_slice(&col);
            }
        }
    }
    Ok(Image {
        width: w,
        height: h,
        rgb,
    })
}

/// Encodes an image as PNG bytes.
///
/// # Errors
/// [`Error::Png`] if encoding fails.
pub fn png_bytes(img: &Image) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, img.width as u32, img.height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(Error::Png)?;
        w.write_image_data(&img.rgb).map_err(Error::Png)?;
    }
    Ok(out)
}

/// Writes an image as PNG (atomically).
///
/// # Errors
/// [`Error::Write`].
pub fn write_png(path: &Path, img: &Image) -> Result<()> {
    let bytes = png_bytes(img)?;
    Ok(atomic_write(path, |f| f.write_all(&bytes))?)
}
