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

/// Pixel visits a canvas allows per pixel of its image (plus [`BASE_WORK`]): once spent, every
/// further primitive is skipped, so one picture costs O(width × height + primitives) whatever
/// the scene holds. The built-in scenes overdraw a few times at most; a hostile one (a thousand
/// image-sized discs) is cut off instead of stalling the server.
pub const WORK_PER_PIXEL: u64 = 32;
/// Pixel visits every canvas allows on top of [`WORK_PER_PIXEL`], for tiny pictures.
pub const BASE_WORK: u64 = 1 << 16;

/// A canvas with a world-to-pixel transform: world x grows right, world y grows up.
///
/// Drawing is total: every primitive is clipped to the image before it loops, accepts any
/// coordinates (NaN, ±∞, 1e300, negative or zero sizes: what cannot be drawn is skipped), and
/// visits at most the pixels of its clipped bounding box; line widths are capped at the
/// image's width + height. The whole canvas visits at most
/// `WORK_PER_PIXEL × width × height + BASE_WORK` pixels.
pub struct Canvas {
    image: Image,
    /// World rectangle shown: (x_min, y_min, x_max, y_max), in metres.
    view: (f64, f64, f64, f64),
    /// Pixels per metre along x and y; `None` when `view` is empty, inverted or not finite
    /// (then nothing but the background is drawn).
    scale: Option<(f64, f64)>,
    /// Pixel visits left.
    budget: u64,
    /// Pixel visits so far (the cost model the tests check).
    work: u64,
    /// Per-row pixel spans of the line being drawn, reused so lines do not allocate.
    spans: Vec<(i64, i64)>,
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
        let pixels = width as usize * height as usize;
        let rgba = background.repeat(pixels);
        let (x0, y0, x1, y1) = view;
        let (sx, sy) = (width as f64 / (x1 - x0), height as f64 / (y1 - y0));
        let drawable = [x0, y0, x1, y1].iter().all(|v| v.is_finite())
            && sx.is_finite()
            && sy.is_finite()
            && sx > 0.0
            && sy > 0.0;
        Ok(Self {
            image: Image {
                width,
                height,
                rgba,
            },
            view,
            scale: drawable.then_some((sx, sy)),
            budget: WORK_PER_PIXEL * pixels as u64 + BASE_WORK,
            work: 0,
            spans: Vec::new(),
        })
    }

    pub fn finish(self) -> Image {
        self.image
    }

    /// Pixel visits so far: bounded by `WORK_PER_PIXEL × width × height + BASE_WORK`.
    pub fn work(&self) -> u64 {
        self.work
    }

    /// Takes `n` visits from the budget; false (and the budget emptied) when they are not left.
    fn spend(&mut self, n: u64) -> bool {
        if n > self.budget {
            self.budget = 0;
            return false;
        }
        self.budget -= n;
        self.work += n;
        true
    }

    /// The pixel position of a world point; `None` when the canvas cannot draw or the point
    /// has no finite pixel position.
    fn to_pixel(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let (sx, sy) = self.scale?;
        let p = ((x - self.view.0) * sx, (self.view.3 - y) * sy);
        (p.0.is_finite() && p.1.is_finite()).then_some(p)
    }

    /// `[lo, hi)` of pixel indices clamped to `0..n`, from float bounds (NaN gives an empty
    /// range; the clamp comes before the cast, so no saturating cast can make a long loop).
    fn clip(lo: f64, hi: f64, n: u32) -> (i64, i64) {
        let n = n as f64;
        let c = |v: f64| if v.is_nan() { 0.0 } else { v.clamp(0.0, n) } as i64;
        (c(lo), c(hi))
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
        let (Some((ax, ay)), Some((bx, by))) = (
            self.to_pixel(x0.min(x1), y0.max(y1)),
            self.to_pixel(x0.max(x1), y0.min(y1)),
        ) else {
            return;
        };
        let (ya, yb) = Self::clip(ay.round(), by.round(), self.image.height);
        let (xa, xb) = Self::clip(ax.round(), bx.round(), self.image.width);
        if xb <= xa {
            return;
        }
        for py in ya..yb {
            if !self.spend((xb - xa) as u64) {
                return;
            }
            for px in xa..xb {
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
        let (Some((cx, cy)), Some((sx, _))) = (self.to_pixel(x, y), self.scale) else {
            return;
        };
        let r = (radius * sx).max(0.5);
        let reach = r + ring.unwrap_or(0.0);
        if reach.is_nan() {
            return;
        }
        let (ya, yb) = Self::clip(
            (cy - reach).floor(),
            (cy + reach).ceil() + 1.0,
            self.image.height,
        );
        let (xa, xb) = Self::clip(
            (cx - reach).floor(),
            (cx + reach).ceil() + 1.0,
            self.image.width,
        );
        if xb <= xa {
            return;
        }
        for py in ya..yb {
            if !self.spend((xb - xa) as u64) {
                return;
            }
            for px in xa..xb {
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

    /// Draws a world line segment `width_px` pixels thick (at least one pixel, at most the
    /// image's width + height): a square of that side swept along the segment, each pixel
    /// painted once.
    pub fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), width_px: f64, color: Rgba) {
        let (Some(a), Some(b)) = (self.to_pixel(x0, y0), self.to_pixel(x1, y1)) else {
            return;
        };
        let (w, h) = (self.image.width as f64, self.image.height as f64);
        // `max` and `min` drop a NaN width: it draws one pixel wide.
        let half = (width_px / 2.0).max(0.5).min(w + h);
        // Only the part of the segment whose squares can reach the image.
        let pad = half + 2.0;
        let Some(((ax, ay), (bx, by))) = clip_segment(a, b, (-pad, -pad, w + pad, h + pad)) else {
            return;
        };
        let steps = (bx - ax).abs().max((by - ay).abs()).ceil().max(1.0) as usize;
        // Row spans: for each image row the squares touch, the leftmost and rightmost pixel.
        let (ymin, ymax) = (
            (ay.min(by) - half).round().max(0.0) as i64,
            ((ay.max(by) + half).round() - 1.0).min(h - 1.0) as i64,
        );
        if ymax < ymin {
            return;
        }
        let rows = (ymax - ymin + 1) as usize;
        let mut spans = std::mem::take(&mut self.spans);
        spans.clear();
        spans.resize(rows, (i64::MAX, i64::MIN));
        let stamp_rows = (2.0 * half + 1.0).min(h) as u64;
        for s in 0..=steps {
            if !self.spend(stamp_rows) {
                self.spans = spans;
                return;
            }
            let t = s as f64 / steps as f64;
            let (px, py) = (ax + (bx - ax) * t, ay + (by - ay) * t);
            let (xa, xb) = ((px - half).round() as i64, (px + half).round() as i64 - 1);
            let (ya, yb) = Self::clip((py - half).round(), (py + half).round(), self.image.height);
            for oy in ya.max(ymin)..yb.min(ymax + 1) {
                let span = &mut spans[(oy - ymin) as usize];
                *span = (span.0.min(xa), span.1.max(xb));
            }
        }
        for (k, &(xa, xb)) in spans.iter().enumerate() {
            let (xa, xb) = (xa.max(0), xb.min(w as i64 - 1));
            if xb < xa {
                continue;
            }
            if !self.spend((xb - xa + 1) as u64) {
                break;
            }
            for px in xa..=xb {
                self.put(px, ymin + k as i64, color);
            }
        }
        self.spans = spans;
    }
}

/// Liang–Barsky: the part of the segment `a`–`b` inside the rectangle `(x0, y0, x1, y1)`, or
/// `None` when none is. A segment wholly inside comes back bit for bit.
fn clip_segment(
    a: (f64, f64),
    b: (f64, f64),
    (x0, y0, x1, y1): (f64, f64, f64, f64),
) -> Option<((f64, f64), (f64, f64))> {
    let inside = |p: (f64, f64)| p.0 >= x0 && p.0 <= x1 && p.1 >= y0 && p.1 <= y1;
    if inside(a) && inside(b) {
        return Some((a, b));
    }
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, a.0 - x0),
        (dx, x1 - a.0),
        (-dy, a.1 - y0),
        (dy, y1 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    if t0.is_nan() || t1.is_nan() || t0 > t1 {
        return None;
    }
    let at = |t: f64| (a.0 + dx * t, a.1 + dy * t);
    let (c, d) = (at(t0), at(t1));
    // Endpoints so far apart that their difference overflows cannot be clipped exactly: skip.
    [c.0, c.1, d.0, d.1]
        .iter()
        .all(|v| v.is_finite())
        .then_some((c, d))
}

/// A 3×5 pixel font for picture labels: each glyph is five rows of three bits, top row first.
/// Upper case; a character it lacks draws as a blank.
fn glyph(ch: char) -> [u8; 5] {
    match ch.to_ascii_uppercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 2, 2, 2],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        ',' => [0, 0, 0, 2, 4],
        ':' => [0, 2, 0, 2, 0],
        '-' => [0, 0, 7, 0, 0],
        '+' => [0, 2, 7, 2, 0],
        '=' => [0, 7, 0, 7, 0],
        '/' => [1, 1, 2, 4, 4],
        '(' => [2, 4, 4, 4, 2],
        ')' => [2, 1, 1, 1, 2],
        '<' => [1, 2, 4, 2, 1],
        '>' => [4, 2, 1, 2, 4],
        '%' => [5, 1, 2, 4, 5],
        'A' => [2, 5, 7, 5, 5],
        'B' => [6, 5, 6, 5, 6],
        'C' => [3, 4, 4, 4, 3],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 6, 4, 7],
        'F' => [7, 4, 6, 4, 4],
        'G' => [3, 4, 5, 5, 3],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'J' => [1, 1, 1, 5, 2],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [2, 5, 5, 5, 2],
        'P' => [6, 5, 6, 4, 4],
        'Q' => [2, 5, 5, 6, 3],
        'R' => [6, 5, 6, 5, 5],
        'S' => [3, 4, 2, 1, 6],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        'X' => [5, 5, 2, 5, 5],
        'Y' => [5, 5, 2, 2, 2],
        'Z' => [7, 1, 2, 4, 7],
        _ => [0; 5],
    }
}

/// Writes `s` at pixel (x, y) of `img` in the 3×5 font, each font pixel a `scale` × `scale`
/// block (a character is 4 × `scale` wide with its gap, 6 × `scale` tall with the line's);
/// what falls outside the picture is clipped.
pub(crate) fn text(img: &mut Image, x: u32, y: u32, scale: u32, s: &str, color: Rgba) {
    for (k, ch) in s.chars().enumerate() {
        let rows = glyph(ch);
        for (ry, bits) in rows.iter().enumerate() {
            for rx in 0..3 {
                if bits & (4 >> rx) == 0 {
                    continue;
                }
                for dy in 0..scale {
                    for dx in 0..scale {
                        let px = x + (k as u32 * 4 + rx) * scale + dx;
                        let py = y + ry as u32 * scale + dy;
                        if px < img.width && py < img.height {
                            let i = 4 * (py * img.width + px) as usize;
                            img.rgba[i..i + 4].copy_from_slice(&color);
                        }
                    }
                }
            }
        }
    }
}

/// Darkens the pixel rectangle [x0, x1) × [y0, y1) of `img` (clipped) by half: a legend's
/// backing, through which the scene still shows.
pub(crate) fn shade(img: &mut Image, (x0, y0): (u32, u32), (x1, y1): (u32, u32)) {
    for y in y0..y1.min(img.height) {
        for x in x0..x1.min(img.width) {
            let i = 4 * (y * img.width + x) as usize;
            for c in &mut img.rgba[i..i + 3] {
                *c /= 2;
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

    /// Every primitive with hostile coordinates and sizes: each terminates, and each visits at
    /// most a few times the image's pixels (before the fix, most of these looped ~2^64 times).
    #[test]
    fn every_primitive_is_clipped_and_bounded_for_hostile_input() {
        let hostile = [
            0.0,
            -1.0,
            0.5,
            1e300,
            -1e300,
            f64::MAX,
            f64::MIN,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1e15,
            -1e15,
        ];
        let views = [
            (0.0, 0.0, 10.0, 10.0),
            (-1e300, -1e300, 1e300, 1e300),
            (0.0, 0.0, 1e-300, 1e-300),
            (0.0, 0.0, 0.0, 0.0),
            (10.0, 10.0, 0.0, 0.0),
            (f64::NAN, 0.0, 1.0, 1.0),
            (f64::NEG_INFINITY, 0.0, f64::INFINITY, 1.0),
        ];
        let mut primitives = 0u64;
        for (w, h) in [(1, 1), (64, 64), (7, 300)] {
            let px = (w * h) as u64;
            for view in views {
                let mut c = Canvas::new(w, h, view, [0, 0, 0, 255]).unwrap();
                for &a in &hostile {
                    for &b in &hostile {
                        // Each primitive on its own: at most its clipped box, a line a few boxes.
                        let before = c.work();
                        c.fill_rect(a, b, -a, 2.0 * b, [1, 2, 3, 255]);
                        c.fill_circle(a, b, a.abs(), [1, 2, 3, 128]);
                        c.stroke_circle(b, a, b, a, [1, 2, 3, 255]);
                        c.line((a, b), (b, a), a.abs(), [1, 2, 3, 255]);
                        c.line((0.0, 0.0), (a, b), 1.0, [1, 2, 3, 255]);
                        c.fill_circle(5.0, 5.0, a, [9, 9, 9, 255]);
                        c.stroke_circle(5.0, 5.0, 1.0, a, [9, 9, 9, 255]);
                        c.line((1.0, 1.0), (9.0, 9.0), b, [9, 9, 9, 255]);
                        primitives += 8;
                        let spent = c.work() - before;
                        // fill and circles: one box each; lines: the squares' rows plus a box.
                        let lines = 3 * (3 * (w + h) as u64 + 6) * h as u64 + 3 * px;
                        assert!(
                            spent <= 5 * px + lines,
                            "{spent} visits for {a} {b} in {view:?}"
                        );
                    }
                }
                assert!(c.work() <= WORK_PER_PIXEL * px + BASE_WORK);
                let img = c.finish();
                assert_eq!(img.rgba.len(), 4 * px as usize);
            }
        }
        assert!(primitives > 10_000);
    }

    #[test]
    fn the_budget_caps_a_picture_of_many_image_sized_primitives() {
        let mut c = Canvas::new(64, 64, (0.0, 0.0, 10.0, 10.0), [0; 4]).unwrap();
        for _ in 0..100_000 {
            c.fill_circle(5.0, 5.0, 100.0, [255, 0, 0, 255]);
            c.line((0.0, 0.0), (10.0, 10.0), 1e9, [255, 0, 0, 255]);
        }
        assert!(c.work() <= WORK_PER_PIXEL * 64 * 64 + BASE_WORK);
        // The early primitives were drawn.
        assert_eq!(c.finish().pixel(32, 32), [255, 0, 0, 255]);
    }

    #[test]
    fn clipped_lines_draw_where_the_segment_crosses_the_image() {
        let mut c = Canvas::new(20, 20, (0.0, 0.0, 20.0, 20.0), [0, 0, 0, 255]).unwrap();
        // A horizontal line at y = 10 from far left to far right.
        c.line((-1e12, 10.0), (1e12, 10.0), 1.0, [255, 255, 255, 255]);
        let img = c.finish();
        for x in 0..20 {
            assert_eq!(img.pixel(x, 10), [255, 255, 255, 255], "x = {x}");
            assert_eq!(img.pixel(x, 5), [0, 0, 0, 255]);
        }
    }

    #[test]
    fn refuses_empty_or_huge_images() {
        assert!(Canvas::new(0, 10, (0.0, 0.0, 1.0, 1.0), [0; 4]).is_err());
        assert!(Canvas::new(10, MAX_RENDER_SIDE + 1, (0.0, 0.0, 1.0, 1.0), [0; 4]).is_err());
    }
}
