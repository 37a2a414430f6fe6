//! A picture of a terrain: the heightmap as a shaded colour image with the
//! treat ring (radius `d` around the spawn point) drawn on it, as PNG.

use std::io::BufWriter;
use std::path::Path;

use crate::error::SimError;
use crate::terrain::HeightMap;

/// An RGB image, row-major from the top.
pub struct Image {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// RGB bytes.
    pub rgb: Vec<u8>,
}

/// Colour stops of a perceptually ordered map (dark blue → yellow).
const STOPS: [[f32; 3]; 5] = [
    [0.27, 0.00, 0.33],
    [0.23, 0.32, 0.55],
    [0.13, 0.57, 0.55],
    [0.37, 0.79, 0.38],
    [0.99, 0.91, 0.14],
];

fn colormap(t: f32) -> [f32; 3] {
    let t = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f32;
    let i = (t as usize).min(STOPS.len() - 2);
    let f = t - i as f32;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    [
        a[0] + (b[0] - a[0]) * f,
        a[1] + (b[1] - a[1]) * f,
        a[2] + (b[2] - a[2]) * f,
    ]
}

/// Renders `map` at `px_per_cell` pixels per cell, top of the image = +y,
/// with a white ring of radius `ring` metres (the treat distance) around
/// the centre and a red dot at the spawn point.
pub fn render(map: &HeightMap, ring: f32, px_per_cell: usize) -> Image {
    let n = map.points_per_side();
    let px = px_per_cell.max(1);
    let (w, h) = (n * px, n * px);
    let (lo, hi) = map.range();
    let span = (hi - lo).max(1e-6);
    let heights = map.heights();
    let res = map.resolution();
    let mut rgb = vec![0u8; w * h * 3];
    let at = |ix: usize, iy: usize| heights[iy.min(n - 1) * n + ix.min(n - 1)];
    for py in 0..h {
        let iy = n - 1 - py / px;
        for qx in 0..w {
            let ix = qx / px;
            let z = at(ix, iy);
            // Hillshade from the north-west so steps and bumps read as relief.
            let dzdx = (at(ix + 1, iy) - at(ix.saturating_sub(1), iy)) / (2.0 * res);
            let dzdy = (at(ix, iy + 1) - at(ix, iy.saturating_sub(1))) / (2.0 * res);
            let shade = (1.0 - 0.35 * (dzdx - dzdy)).clamp(0.55, 1.25);
            let c = colormap((z - lo) / span);
            let o = (py * w + qx) * 3;
            for k in 0..3 {
                rgb[o + k] = (c[k] * shade * 255.0).clamp(0.0, 255.0) as u8;
            }
        }
    }
    let mut img = Image {
        width: w,
        height: h,
        rgb,
    };
    // Pixel centre → metres from the map centre.
    let m_per_px = res / px as f32;
    let centre = 0.5 * (w as f32 - 1.0);
    let ring_width = (0.6 * px as f32).max(1.5);
    for py in 0..h {
        for qx in 0..w {
            let dx = (qx as f32 - centre) * m_per_px;
            let dy = (py as f32 - centre) * m_per_px;
            let r = (dx * dx + dy * dy).sqrt();
            if ring > 0.0 && ((r - ring) / m_per_px).abs() < ring_width {
                img.put(qx, py, [255, 255, 255]);
            }
            if r < 0.15 {
                img.put(qx, py, [230, 40, 40]);
            }
        }
    }
    img
}

impl Image {
    fn put(&mut self, x: usize, y: usize, c: [u8; 3]) {
        let o = (y * self.width + x) * 3;
        self.rgb[o..o + 3].copy_from_slice(&c);
    }

    /// Writes the image as an 8-bit RGB PNG.
    pub fn write_png(&self, path: &Path) -> Result<(), SimError> {
        let fail = |message: String| SimError::Image {
            file: path.to_path_buf(),
            message,
        };
        let file = std::fs::File::create(path).map_err(|e| fail(e.to_string()))?;
        let mut enc =
            png::Encoder::new(BufWriter::new(file), self.width as u32, self.height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(|e| fail(e.to_string()))?;
        writer
            .write_image_data(&self.rgb)
            .map_err(|e| fail(e.to_string()))?;
        writer.finish().map_err(|e| fail(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pedigree_proto::config::MapConfig;
    use pedigree_proto::{TerrainGenome, TerrainKind};

    #[test]
    fn png_decodes_with_the_ring_drawn() {
        let map = crate::terrain::generate(
            &TerrainGenome::new(TerrainKind::StairsUp, 0.6, 1),
            &MapConfig {
                size: 8.0,
                resolution: 0.1,
            },
        );
        let img = render(&map, 2.0, 2);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.png");
        img.write_png(&path).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (162, 162));
        // A pixel on the ring, 2 m right of the centre, is white.
        let (cx, cy) = (80 + 40, 80);
        let o = (cy * 162 + cx) * 3;
        assert_eq!(&buf[o..o + 3], &[255, 255, 255]);
    }
}
