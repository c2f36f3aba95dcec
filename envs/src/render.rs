//! The shared top-down canvas every env renders into, and PNG encoding.

use crate::EnvError;

/// Largest width or height `render` accepts; bigger requests are refused, not allocated.
pub const MAX_RENDER_SIDE: u32 = 4096;

/// An RGBA image, 8 bits per channel, rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
}

impl Image {
    pub fn to_png(&self) -> Vec<u8> {
        let mut out = Vec::new();
        let mut encoder = png::Encoder::new(&mut out, self.width, self.height);
        encoder.set_color(png::ColorType::Rgba);
        encoder.set_depth(png::BitDepth::Eight);
        // Writing into a Vec of the right length cannot fail.
        let mut writer = encoder.write_header().expect("PNG header into memory");
        writer
            .write_image_data(&self.rgba)
            .expect("PNG data into memory");
        writer.finish().expect("PNG end into memory");
        out
    }

    pub fn pixel(&self, x: u32, y: u32) -> [u8; 4] {
        let i = 4 * (y as usize * self.width as usize + x as usize);
        self.rgba[i..i + 4].try_into().expect("4 bytes")
    }
}

pub type Rgba = [u8; 4];

/// A canvas with a world-to-pixel transform: world x grows right, world y grows up.
pub struct Canvas {
    image: Image,
    /// World rectangle shown: (x_min, y_min, x_max, y_max), in metres.
    view: (f64, f64, f64, f64),
}

impl Canvas {
    /// A canvas of `width × height` pixels showing the world rectangle `view`, filled with
    /// `background`. Refuses sizes of 0 or above [`MAX_RENDER_SIDE`].
    pub fn new(
        width: u32,
        height: u32,
        view: (f64, f64, f64, f64),
        background: Rgba,
    ) -> Result<Self, EnvError> {
        if width == 0 || height == 0 || width > MAX_RENDER_SIDE || height > MAX_RENDER_SIDE {
            return Err(EnvError::InvalidArgument(format!(
                "render size {width}×{height}: each side must be in 1..={MAX_RENDER_SIDE}"
            )));
        }
        let rgba = background.repeat(width as usize * height as usize);
        Ok(Self {
            image: Image {
                width,
                height,
                rgba,
            },
            view,
        })
    }

    pub fn finish(self) -> Image {
        self.image
    }

    /// Pixels per metre along x and y.
    fn scale(&self) -> (f64, f64) {
        let (x0, y0, x1, y1) = self.view;
        (
            self.image.width as f64 / (x1 - x0),
            self.image.height as f64 / (y1 - y0),
        )
    }

    fn to_pixel(&self, x: f64, y: f64) -> (f64, f64) {
        let (sx, sy) = self.scale();
        ((x - self.view.0) * sx, (self.view.3 - y) * sy)
    }

    fn put(&mut self, px: i64, py: i64, color: Rgba) {
        if px < 0 || py < 0 || px >= self.image.width as i64 || py >= self.image.height as i64 {
            return;
        }
        let i = 4 * (py as usize * self.image.width as usize + px as usize);
        let a = color[3] as u32;
        for (dst, &src) in self.image.rgba[i..i + 3].iter_mut().zip(&color[..3]) {
            *dst = ((src as u32 * a + *dst as u32 * (255 - a)) / 255) as u8;
        }
        self.image.rgba[i + 3] = 255;
    }

    /// Fills the axis-aligned world rectangle `[x0, x1] × [y0, y1]`.
    pub fn fill_rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, color: Rgba) {
        let (ax, ay) = self.to_pixel(x0.min(x1), y0.max(y1));
        let (bx, by) = self.to_pixel(x0.max(x1), y0.min(y1));
        for py in ay.round() as i64..by.round() as i64 {
            for px in ax.round() as i64..bx.round() as i64 {
                self.put(px, py, color);
            }
        }
    }

    /// Fills the world disc of `radius` metres around `(x, y)` (drawn at least one pixel wide).
    pub fn fill_circle(&mut self, x: f64, y: f64, radius: f64, color: Rgba) {
        self.circle(x, y, radius, color, None);
    }

    /// Draws the outline of a world circle, `width_px` pixels thick.
    pub fn stroke_circle(&mut self, x: f64, y: f64, radius: f64, width_px: f64, color: Rgba) {
        self.circle(x, y, radius, color, Some(width_px));
    }

    fn circle(&mut self, x: f64, y: f64, radius: f64, color: Rgba, ring: Option<f64>) {
        let (cx, cy) = self.to_pixel(x, y);
        let r = (radius * self.scale().0).max(0.5);
        let reach = r + ring.unwrap_or(0.0);
        for py in (cy - reach).floor() as i64..=(cy + reach).ceil() as i64 {
            for px in (cx - reach).floor() as i64..=(cx + reach).ceil() as i64 {
                let d = ((px as f64 + 0.5 - cx).powi(2) + (py as f64 + 0.5 - cy).powi(2)).sqrt();
                let inside = match ring {
                    None => d <= r,
                    Some(w) => (d - r).abs() <= w / 2.0,
                };
                if inside {
                    self.put(px, py, color);
                }
            }
        }
    }

    /// Draws a world line segment `width_px` pixels thick.
    pub fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), width_px: f64, color: Rgba) {
        let (ax, ay) = self.to_pixel(x0, y0);
        let (bx, by) = self.to_pixel(x1, y1);
        let steps = (bx - ax).abs().max((by - ay).abs()).ceil().max(1.0) as usize;
        let half = (width_px / 2.0).max(0.5);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let (px, py) = (ax + (bx - ax) * t, ay + (by - ay) * t);
            for oy in (py - half).round() as i64..=(py + half).round() as i64 - 1 {
                for ox in (px - half).round() as i64..=(px + half).round() as i64 - 1 {
                    self.put(ox, oy, color);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_y_points_up_and_png_decodes() {
        let mut c = Canvas::new(100, 50, (0.0, 0.0, 100.0, 50.0), [0, 0, 0, 255]).unwrap();
        c.fill_circle(10.0, 40.0, 3.0, [255, 0, 0, 255]);
        let img = c.finish();
        // World y = 40 of 50 is near the top of the image.
        assert_eq!(img.pixel(10, 10), [255, 0, 0, 255]);
        assert_eq!(img.pixel(10, 40), [0, 0, 0, 255]);
        let png = img.to_png();
        let decoder = png::Decoder::new(std::io::Cursor::new(png));
        let reader = decoder.read_info().unwrap();
        assert_eq!((reader.info().width, reader.info().height), (100, 50));
    }

    #[test]
    fn refuses_empty_or_huge_images() {
        assert!(Canvas::new(0, 10, (0.0, 0.0, 1.0, 1.0), [0; 4]).is_err());
        assert!(Canvas::new(10, MAX_RENDER_SIDE + 1, (0.0, 0.0, 1.0, 1.0), [0; 4]).is_err());
    }
}
