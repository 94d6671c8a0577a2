//! Meshes drawn to PNG with a per-face scalar.
//!
//! A small software rasteriser (orthographic camera, z-buffer, flat Lambert
//! shading) makes the mesh images; plotters adds the title and colour bar.
//! Values are coloured with the sequential [`viridis`] map.

use std::path::Path;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::plot::{ensure_font, viridis, PlotError};

/// Direction the mesh is seen from. Same convention as matplotlib's
/// `view_init`: the camera sits at azimuth `azimuth_deg` around +z (0 = on
/// +x, 90 = on +y) and `elevation_deg` above the xy plane; +z is up on screen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    /// Degrees around +z, from +x towards +y.
    pub azimuth_deg: f64,
    /// Degrees above the xy plane.
    pub elevation_deg: f64,
}

/// An RGB picture with its depth buffer.
#[derive(Clone, Debug)]
pub struct Image {
    /// Pixels across.
    pub width: usize,
    /// Pixels down.
    pub height: usize,
    /// `3 * width * height` bytes, row-major from the top-left.
    pub rgb: Vec<u8>,
    /// Per pixel, distance along the view direction from the plane through
    /// the mesh centre (smaller = nearer); `f32::INFINITY` where nothing was
    /// drawn.
    pub depth: Vec<f32>,
}

/// Colour of faces without a value (or colour).
const NO_VALUE: (u8, u8, u8) = (215, 215, 215);
/// Lit fraction of a face seen edge-on, so grazing faces keep their hue.
const AMBIENT: f64 = 0.3;
/// Fraction of the image left free on each side.
const MARGIN: f64 = 0.05;

/// The orthographic projection [`rasterise`] uses, exposed so that lines and
/// points can be drawn over its image in the same place.
#[derive(Clone, Debug)]
pub struct Camera {
    centre: [f64; 3],
    right: [f64; 3],
    up: [f64; 3],
    /// Unit vector from the centre towards the camera.
    toward: [f64; 3],
    scale: f64,
    width: usize,
    height: usize,
    /// How far behind the surface a line may lie and still be drawn.
    line_tolerance: f64,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn finite3(p: &[f64; 3]) -> bool {
    p.iter().all(|v| v.is_finite())
}

/// The three corners of face `f`, if all exist and are finite.
fn corners(positions: &[[f64; 3]], f: &[u32; 3]) -> Option<[[f64; 3]; 3]> {
    let get = |i: u32| positions.get(i as usize).copied().filter(finite3);
    Some([get(f[0])?, get(f[1])?, get(f[2])?])
}

impl Camera {
    /// Looks at the bounding-box centre of the vertices the faces use (all
    /// finite vertices if no face is usable) from `view`, scaled so they fit
    /// a `width` x `height` image with a 5% margin.
    pub fn fit(positions: &[[f64; 3]], faces: &[[u32; 3]], view: &View, width: usize, height: usize) -> Camera {
        let (az, el) = (view.azimuth_deg.to_radians(), view.elevation_deg.to_radians());
        let (az, el) = (if az.is_finite() { az } else { 0.0 }, if el.is_finite() { el } else { 0.0 });
        let toward = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
        let right = [-az.sin(), az.cos(), 0.0];
        let up = cross(toward, right);

        let mut used: Vec<[f64; 3]> = faces.iter().filter_map(|f| corners(positions, f)).flatten().collect();
        if used.is_empty() {
            used = positions.iter().copied().filter(finite3).collect();
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in &used {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let centre = if used.is_empty() { [0.0; 3] } else { [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k])) };
        let (mut ex, mut ey, mut ez) = (0.0f64, 0.0f64, 0.0f64);
        for p in &used {
            let d = sub(*p, centre);
            ex = ex.max(dot(d, right).abs());
            ey = ey.max(dot(d, up).abs());
            ez = ez.max(dot(d, toward).abs());
        }
        let (w, h) = (width as f64, height as f64);
        let sx = if ex > 0.0 { 0.5 * w * (1.0 - 2.0 * MARGIN) / ex } else { f64::INFINITY };
        let sy = if ey > 0.0 { 0.5 * h * (1.0 - 2.0 * MARGIN) / ey } else { f64::INFINITY };
        let mut scale = sx.min(sy);
        if !(scale.is_finite() && scale > 0.0) {
            scale = 1.0;
        }
        // A line on the surface can be off the interpolated surface depth by
        // a pixel or two's worth of slope; a few pixels or 2% of the depth
        // extent covers that without showing lines through the mesh.
        let line_tolerance = (3.0 / scale).max(0.02 * ez);
        Camera { centre, right, up, toward, scale, width, height, line_tolerance }
    }

    /// `[x, y, depth]`: pixel coordinates (x right, y down; pixel `(i, j)`
    /// covers `i..i+1`, `j..j+1`) and depth as in [`Image::depth`].
    pub fn project(&self, p: [f64; 3]) -> [f64; 3] {
        let d = sub(p, self.centre);
        [
            0.5 * self.width as f64 + self.scale * dot(d, self.right),
            0.5 * self.height as f64 - self.scale * dot(d, self.up),
            -dot(d, self.toward),
        ]
    }
}

/// Rasterises triangles with a z-buffer: flat colour per face from
/// `face_rgb` (light grey where it has no entry), Lambert shading with a head
/// light (|n·view|, so back faces are lit too), background white; the mesh
/// is fitted into the image with a margin (see [`Camera::fit`]). Faces with
/// missing or non-finite vertices are skipped.
pub fn rasterise(
    positions: &[[f64; 3]],
    faces: &[[u32; 3]],
    face_rgb: &[(u8, u8, u8)],
    view: &View,
    width: usize,
    height: usize,
) -> Image {
    let camera = Camera::fit(positions, faces, view, width, height);
    rasterise_with(&camera, positions, faces, face_rgb)
}

/// [`rasterise`] with a given camera (its image size is the camera's).
pub fn rasterise_with(camera: &Camera, positions: &[[f64; 3]], faces: &[[u32; 3]], face_rgb: &[(u8, u8, u8)]) -> Image {
    let (w, h) = (camera.width, camera.height);
    let mut img = Image { width: w, height: h, rgb: vec![255; 3 * w * h], depth: vec![f32::INFINITY; w * h] };
    if w == 0 || h == 0 {
        return img;
    }
    for (fi, f) in faces.iter().enumerate() {
        let Some([a, b, c]) = corners(positions, f) else { continue };
        let n = cross(sub(b, a), sub(c, a));
        let len = dot(n, n).sqrt();
        if !len.is_normal() {
            continue;
        }
        let light = AMBIENT + (1.0 - AMBIENT) * (dot(n, camera.toward).abs() / len).min(1.0);
        let (r, g, bl) = face_rgb.get(fi).copied().unwrap_or(NO_VALUE);
        let shade = |v: u8| (v as f64 * light).round() as u8;
        let colour = [shade(r), shade(g), shade(bl)];

        let [p0, p1, p2] = [a, b, c].map(|p| camera.project(p));
        let area = (p1[0] - p0[0]) * (p2[1] - p0[1]) - (p1[1] - p0[1]) * (p2[0] - p0[0]);
        if !area.is_finite() || area.abs() <= 1e-12 {
            continue;
        }
        // Pixel rows/columns whose centres may lie inside, clipped to the image
        // in floating point first so huge coordinates cannot overflow.
        let span = |lo: f64, hi: f64, n: usize| {
            let lo = (lo - 0.5).ceil().max(0.0);
            let hi = (hi - 0.5).floor().min(n as f64 - 1.0);
            (lo as usize, hi as isize)
        };
        let (x0, x1) = span(p0[0].min(p1[0]).min(p2[0]), p0[0].max(p1[0]).max(p2[0]), w);
        let (y0, y1) = span(p0[1].min(p1[1]).min(p2[1]), p0[1].max(p1[1]).max(p2[1]), h);
        if x1 < x0 as isize || y1 < y0 as isize {
            continue;
        }
        let inv = 1.0 / area;
        // Barycentric weights are affine in the pixel position: step them.
        let edge =
            |u: [f64; 3], v: [f64; 3], x: f64, y: f64| ((v[0] - u[0]) * (y - u[1]) - (v[1] - u[1]) * (x - u[0])) * inv;
        let (cx, cy) = (x0 as f64 + 0.5, y0 as f64 + 0.5);
        let base = [edge(p1, p2, cx, cy), edge(p2, p0, cx, cy), edge(p0, p1, cx, cy)];
        let dx = [-(p2[1] - p1[1]) * inv, -(p0[1] - p2[1]) * inv, -(p1[1] - p0[1]) * inv];
        let dy = [(p2[0] - p1[0]) * inv, (p0[0] - p2[0]) * inv, (p1[0] - p0[0]) * inv];
        // Tolerance so that pixel centres on a shared edge are not lost to
        // rounding on both sides.
        const EPS: f64 = -1e-9;
        for y in y0..=y1 as usize {
            let row = (y - y0) as f64;
            for x in x0..=x1 as usize {
                let col = (x - x0) as f64;
                let l = [0, 1, 2].map(|k| base[k] + dx[k] * col + dy[k] * row);
                if l[0] < EPS || l[1] < EPS || l[2] < EPS {
                    continue;
                }
                let z = (l[0] * p0[2] + l[1] * p1[2] + l[2] * p2[2]) as f32;
                let i = y * w + x;
                if z < img.depth[i] {
                    img.depth[i] = z;
                    img.rgb[3 * i..3 * i + 3].copy_from_slice(&colour);
                }
            }
        }
    }
    img
}

/// Draws `edges` as one-pixel lines of colour `rgb` over an image made with
/// `camera`. Depth-tested approximately: a line pixel is drawn unless it lies
/// clearly behind the surface already drawn there, so edges on the visible
/// surface show and those on the far side do not. Edges with missing or
/// non-finite vertices are skipped.
pub fn draw_edges(img: &mut Image, camera: &Camera, positions: &[[f64; 3]], edges: &[[u32; 2]], rgb: (u8, u8, u8)) {
    let (w, h) = (img.width, img.height);
    if w == 0 || h == 0 || img.rgb.len() != 3 * w * h || img.depth.len() != w * h {
        return;
    }
    let tol = camera.line_tolerance;
    for e in edges {
        let get = |i: u32| positions.get(i as usize).copied().filter(finite3);
        let (Some(a), Some(b)) = (get(e[0]), get(e[1])) else { continue };
        let (p, q) = (camera.project(a), camera.project(b));
        let len = (q[0] - p[0]).abs().max((q[1] - p[1]).abs());
        // Bounded so a wild vertex cannot make one edge take forever.
        let steps = len.ceil().clamp(1.0, 4.0 * (w + h) as f64) as usize;
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let (x, y) = (p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]));
            if !(x >= 0.0 && y >= 0.0 && x < w as f64 && y < h as f64) {
                continue;
            }
            let i = y as usize * w + x as usize;
            let z = p[2] + t * (q[2] - p[2]);
            if z <= img.depth[i] as f64 + tol {
                img.rgb[3 * i..3 * i + 3].copy_from_slice(&[rgb.0, rgb.1, rgb.2]);
            }
        }
    }
}

/// What [`write_mesh_picture`] draws.
#[derive(Clone, Copy, Debug)]
pub struct MeshPicture<'a> {
    /// Picture title.
    pub title: &'a str,
    /// What the values are (the colour bar's label).
    pub value_label: &'a str,
    /// Vertex positions of the mesh drawn.
    pub positions: &'a [[f64; 3]],
    /// Its triangles, as indices into `positions`.
    pub faces: &'a [[u32; 3]],
    /// One value per face; NaN (or infinite) = no value, drawn light grey.
    pub face_values: &'a [f64],
    /// Colour range; default min..max of the finite values.
    pub range: Option<(f64, f64)>,
    /// Drawn side by side, each fitted separately.
    pub views: &'a [View],
    /// Edges (e.g. patch boundaries) drawn as thin dark lines on top, with an
    /// approximate depth test (see [`draw_edges`]).
    pub outline: Option<&'a [[u32; 2]]>,
}

/// Width of one view in [`write_mesh_picture`].
const VIEW_WIDTH: u32 = 640;
/// Height of the whole picture.
const PICTURE_HEIGHT: u32 = 700;
/// Width of the colour bar column.
const BAR_WIDTH: u32 = 120;
/// Height of the title row.
const TITLE_HEIGHT: u32 = 50;

/// The colour range: the given one when finite (in either order), else the
/// finite values' min..max, else 0..1.
fn value_range(values: &[f64], given: Option<(f64, f64)>) -> (f64, f64) {
    if let Some((a, b)) = given {
        if a.is_finite() && b.is_finite() {
            return (a.min(b), a.max(b));
        }
    }
    let (lo, hi) = values
        .iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    if lo <= hi {
        (lo, hi)
    } else {
        (0.0, 1.0)
    }
}

/// Colour of `v` on `lo..hi`; the middle of the map for a degenerate range.
fn value_colour(v: f64, (lo, hi): (f64, f64)) -> (u8, u8, u8) {
    if !v.is_finite() {
        return NO_VALUE;
    }
    let span = hi - lo;
    viridis(if span > 0.0 && span.is_finite() { (v - lo) / span } else { 0.5 })
}

/// Short label for a colour bar end.
fn format_value(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{v:.3e}")
    } else {
        // Four significant digits, trailing zeros dropped.
        let decimals = if a == 0.0 { 0 } else { (3.0 - a.log10().floor()).clamp(0.0, 6.0) as usize };
        let s = format!("{v:.decimals$}");
        let s = if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.') } else { &s };
        if s == "-0" {
            "0".into()
        } else {
            s.into()
        }
    }
}

fn check(pic: &MeshPicture) -> Result<(), PlotError> {
    if pic.faces.is_empty() {
        return Err(PlotError::Empty("no faces".into()));
    }
    if pic.views.is_empty() {
        return Err(PlotError::Empty("no views".into()));
    }
    if pic.face_values.len() != pic.faces.len() {
        return Err(PlotError::LengthMismatch {
            left: "face_values".into(),
            left_len: pic.face_values.len(),
            right: "faces".into(),
            right_len: pic.faces.len(),
        });
    }
    let n = pic.positions.len();
    for (index, f) in pic.faces.iter().enumerate() {
        if let Some(&vertex) = f.iter().find(|&&v| v as usize >= n) {
            return Err(PlotError::IndexOutOfRange { what: "face", index, vertex, vertices: n });
        }
    }
    for (index, e) in pic.outline.unwrap_or(&[]).iter().enumerate() {
        if let Some(&vertex) = e.iter().find(|&&v| v as usize >= n) {
            return Err(PlotError::IndexOutOfRange { what: "outline edge", index, vertex, vertices: n });
        }
    }
    Ok(())
}

/// Writes a PNG of the mesh coloured by `face_values` (viridis; light grey
/// for no value), one shaded view per entry of `views` side by side (640 px
/// each, 700 px high), the title on top and a colour bar with the min/max
/// labels and `value_label` on the right.
pub fn write_mesh_picture(pic: &MeshPicture, png: &Path) -> Result<(), PlotError> {
    check(pic)?;
    ensure_font();
    let range = value_range(pic.face_values, pic.range);
    let colours: Vec<_> = pic.face_values.iter().map(|&v| value_colour(v, range)).collect();
    let (vw, vh) = (VIEW_WIDTH, PICTURE_HEIGHT - TITLE_HEIGHT);
    let images: Vec<Image> = pic
        .views
        .iter()
        .map(|view| {
            let camera = Camera::fit(pic.positions, pic.faces, view, vw as usize, vh as usize);
            let mut img = rasterise_with(&camera, pic.positions, pic.faces, &colours);
            if let Some(edges) = pic.outline {
                draw_edges(&mut img, &camera, pic.positions, edges, (25, 25, 25));
            }
            img
        })
        .collect();
    let any_missing = pic.face_values.iter().any(|v| !v.is_finite());
    let size = (vw * pic.views.len() as u32 + BAR_WIDTH, PICTURE_HEIGHT);
    let root = BitMapBackend::new(png, size).into_drawing_area();
    draw_picture(&root, pic, &images, range, any_missing).map_err(|e| PlotError::draw(png, e))?;
    root.present().map_err(|e| PlotError::draw(png, e))
}

fn draw_picture<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    pic: &MeshPicture,
    images: &[Image],
    (lo, hi): (f64, f64),
    any_missing: bool,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let (w, _) = root.dim_in_pixel();
    root.draw(&Text::new(
        pic.title,
        (w as i32 / 2, TITLE_HEIGHT as i32 / 2),
        ("sans-serif", 26).into_text_style(root).pos(Pos::new(HPos::Center, VPos::Center)),
    ))?;
    let caption = ("sans-serif", 15).into_text_style(root);
    for (k, (img, view)) in images.iter().zip(pic.views).enumerate() {
        let x = k as i32 * VIEW_WIDTH as i32;
        if let Some(el) =
            BitMapElement::with_ref((x, TITLE_HEIGHT as i32), (img.width as u32, img.height as u32), &img.rgb)
        {
            root.draw(&el)?;
        }
        let label = format!("azimuth {}°, elevation {}°", view.azimuth_deg, view.elevation_deg);
        root.draw(&Text::new(label, (x + 10, TITLE_HEIGHT as i32 + 4), caption.clone()))?;
    }

    // The colour bar: a column of the map, its ends labelled with the range.
    let bar_x = images.len() as i32 * VIEW_WIDTH as i32 + 15;
    let (top, bottom) = (TITLE_HEIGHT as i32 + 60, PICTURE_HEIGHT as i32 - 90);
    let bar_w = 28;
    let rows = (bottom - top).max(1);
    for r in 0..rows {
        // A single value: everything has the middle colour, so the bar too.
        let t = if hi > lo { 1.0 - (r as f64 + 0.5) / rows as f64 } else { 0.5 };
        let (cr, cg, cb) = viridis(t);
        root.draw(&Rectangle::new([(bar_x, top + r), (bar_x + bar_w, top + r + 1)], RGBColor(cr, cg, cb).filled()))?;
    }
    root.draw(&Rectangle::new([(bar_x, top), (bar_x + bar_w, bottom)], BLACK.stroke_width(1)))?;
    let ticks = ("sans-serif", 15).into_text_style(root);
    let left_mid = |y| (bar_x + bar_w + 6, y);
    let mid_left = ticks.pos(Pos::new(HPos::Left, VPos::Center));
    if hi > lo {
        root.draw(&Text::new(format_value(hi), left_mid(top), mid_left.clone()))?;
        root.draw(&Text::new(format_value(0.5 * (lo + hi)), left_mid((top + bottom) / 2), mid_left.clone()))?;
        root.draw(&Text::new(format_value(lo), left_mid(bottom), mid_left.clone()))?;
    } else {
        root.draw(&Text::new(format_value(lo), left_mid((top + bottom) / 2), mid_left.clone()))?;
    }
    // The label sits above the bar, horizontal, so any length stays readable.
    root.draw(&Text::new(
        pic.value_label,
        (bar_x + bar_w / 2, top - 30),
        ("sans-serif", 16).into_text_style(root).pos(Pos::new(HPos::Center, VPos::Center)),
    ))?;
    if any_missing {
        let y = bottom + 30;
        let (r, g, b) = NO_VALUE;
        root.draw(&Rectangle::new([(bar_x, y), (bar_x + bar_w, y + 18)], RGBColor(r, g, b).filled()))?;
        root.draw(&Rectangle::new([(bar_x, y), (bar_x + bar_w, y + 18)], BLACK.stroke_width(1)))?;
        root.draw(&Text::new("no value", left_mid(y + 9), mid_left))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRONT: View = View { azimuth_deg: 0.0, elevation_deg: 0.0 };

    fn px(img: &Image, x: usize, y: usize) -> (u8, u8, u8) {
        let i = 3 * (y * img.width + x);
        (img.rgb[i], img.rgb[i + 1], img.rgb[i + 2])
    }

    /// A triangle in the plane x = `x`, facing +x (the FRONT camera).
    fn facing(x: f64, s: f64) -> [[f64; 3]; 3] {
        [[x, -s, -s], [x, s, -s], [x, 0.0, s]]
    }

    #[test]
    fn single_triangle_is_drawn_where_projected() {
        let positions = facing(0.0, 1.0).to_vec();
        let faces = [[0, 1, 2]];
        let red = (200, 30, 30);
        let img = rasterise(&positions, &faces, &[red], &FRONT, 100, 80);
        assert_eq!((img.rgb.len(), img.depth.len()), (3 * 100 * 80, 100 * 80));
        let cam = Camera::fit(&positions, &faces, &FRONT, 100, 80);
        let centroid = [0.0, 0.0, -1.0 / 3.0];
        let [x, y, _] = cam.project(centroid);
        let c = px(&img, x as usize, y as usize);
        // Facing the head light: fully lit, so the face colour itself.
        assert_eq!(c, red);
        assert!(img.depth[y as usize * 100 + x as usize].is_finite());
        // A top corner is outside the triangle (it is wide at the bottom).
        assert_eq!(px(&img, 1, 1), (255, 255, 255));
        assert_eq!(img.depth[100 + 1], f32::INFINITY);
        // +y is to the right from the FRONT (+x) side, +z up.
        let [rx, ..] = cam.project([0.0, 1.0, 0.0]);
        let [_, uy, _] = cam.project([0.0, 0.0, 1.0]);
        assert!(rx > 50.0 && uy < 40.0);
    }

    #[test]
    fn tilted_and_back_faces_are_shaded_not_black() {
        // Seen at 60° from its normal: lit by ambient + cos 60°.
        let positions = facing(0.0, 1.0).to_vec();
        let view = View { azimuth_deg: 60.0, elevation_deg: 0.0 };
        let c = (200, 100, 50);
        let img = rasterise(&positions, &[[0, 1, 2]], &[c], &view, 64, 64);
        let cam = Camera::fit(&positions, &[[0, 1, 2]], &view, 64, 64);
        let [x, y, _] = cam.project([0.0, 0.0, -1.0 / 3.0]);
        let got = px(&img, x as usize, y as usize);
        let k = AMBIENT + (1.0 - AMBIENT) * 0.5;
        let near = |v: u8, full: f64| (v as f64 - full * k).abs() <= 1.0;
        assert!(near(got.0, 200.0) && near(got.1, 100.0) && near(got.2, 50.0), "{got:?}");
        // Reversed winding (a back face) is lit the same.
        let back = rasterise(&positions, &[[0, 2, 1]], &[c], &view, 64, 64);
        assert_eq!(px(&back, x as usize, y as usize), got);
    }

    #[test]
    fn nearer_triangle_wins() {
        // Two overlapping triangles; the one at x = 1 is nearer the +x camera.
        for order in [[0, 1], [1, 0]] {
            let mut positions = facing(-1.0, 1.0).to_vec();
            positions.extend(facing(1.0, 0.5));
            let tris = [[0u32, 1, 2], [3, 4, 5]];
            let cols = [(0, 0, 200), (0, 200, 0)];
            let faces = [tris[order[0]], tris[order[1]]];
            let rgb = [cols[order[0]], cols[order[1]]];
            let img = rasterise(&positions, &faces, &rgb, &FRONT, 90, 90);
            let cam = Camera::fit(&positions, &faces, &FRONT, 90, 90);
            let [x, y, _] = cam.project([1.0, 0.0, -0.5 / 3.0]);
            assert_eq!(px(&img, x as usize, y as usize), (0, 200, 0), "order {order:?}");
            // Outside the small one but inside the big one: the far face shows.
            let [x, y, _] = cam.project([-1.0, 0.0, -0.9]);
            assert_eq!(px(&img, x as usize, y as usize), (0, 0, 200), "order {order:?}");
        }
    }

    #[test]
    fn closed_mesh_has_no_cracks() {
        let m = crate::mesh::shapes::icosphere(3);
        let colours = vec![(10, 200, 10); m.faces.len()];
        for view in [FRONT, View { azimuth_deg: 37.0, elevation_deg: -61.0 }] {
            let img = rasterise(&m.positions, &m.faces, &colours, &view, 121, 101);
            let cam = Camera::fit(&m.positions, &m.faces, &view, 121, 101);
            let [cx, cy, _] = cam.project([0.0; 3]);
            let r = cam.project(cam.right)[0] - cx;
            for y in 0..101 {
                for x in 0..121 {
                    let d = ((x as f64 + 0.5 - cx).powi(2) + (y as f64 + 0.5 - cy).powi(2)).sqrt();
                    if d < 0.95 * r {
                        assert_ne!(px(&img, x, y), (255, 255, 255), "hole at {x},{y} from {view:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn bad_input_does_not_panic() {
        let nan = [[f64::NAN, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let img = rasterise(&nan, &[[0, 1, 2], [0, 1, 7]], &[], &FRONT, 10, 10);
        assert!(img.rgb.iter().all(|&v| v == 255));
        let empty = rasterise(&[], &[], &[], &FRONT, 0, 0);
        assert!(empty.rgb.is_empty());
        // All vertices in one point; a line (degenerate triangle); a vast one.
        let point = [[1.0, 1.0, 1.0]; 3];
        rasterise(&point, &[[0, 1, 2]], &[(1, 2, 3)], &FRONT, 10, 10);
        let huge = [[0.0, -1e300, -1e300], [0.0, 1e300, -1e300], [0.0, 0.0, 1e300], [0.0, 0.0, 0.0]];
        rasterise(&huge, &[[0, 1, 2]], &[(1, 2, 3)], &View { azimuth_deg: f64::NAN, elevation_deg: 1e9 }, 10, 10);
        let mut img = rasterise(&point, &[[0, 1, 2]], &[], &FRONT, 10, 10);
        let cam = Camera::fit(&point, &[[0, 1, 2]], &FRONT, 10, 10);
        draw_edges(&mut img, &cam, &huge, &[[0, 1], [2, 9]], (0, 0, 0));
    }

    #[test]
    fn ranges_and_labels() {
        assert_eq!(value_range(&[3.0, f64::NAN, -1.0], None), (-1.0, 3.0));
        assert_eq!(value_range(&[f64::NAN], None), (0.0, 1.0));
        assert_eq!(value_range(&[1.0], Some((5.0, 2.0))), (2.0, 5.0));
        assert_eq!(value_range(&[1.0], Some((f64::NAN, 2.0))), (1.0, 1.0));
        assert_eq!(value_colour(4.0, (4.0, 4.0)), viridis(0.5));
        assert_eq!(value_colour(f64::NAN, (0.0, 1.0)), NO_VALUE);
        assert_eq!(format_value(0.5), "0.5");
        assert_eq!(format_value(-0.0), "0");
        assert_eq!(format_value(12.0), "12");
        assert_eq!(format_value(1.29243), "1.292");
        assert_eq!(format_value(0.11923), "0.1192");
        assert_eq!(format_value(1230.0), "1230");
        assert_eq!(format_value(1.5e-7), "1.500e-7");
    }

    fn sphere_picture(dir: &Path, name: &str, constant: bool, outline: bool) -> std::path::PathBuf {
        let m = crate::mesh::shapes::icosphere(3);
        let values: Vec<f64> = m
            .faces
            .iter()
            .map(|f| if constant { 2.0 } else { f.iter().map(|&v| m.positions[v as usize][2]).sum::<f64>() / 3.0 })
            .collect();
        // Every edge of the faces whose centroid is near the equator.
        let edges: Vec<[u32; 2]> = m
            .faces
            .iter()
            .zip(&values)
            .filter(|(_, &z)| z.abs() < 0.05)
            .flat_map(|(f, _)| [[f[0], f[1]], [f[1], f[2]], [f[2], f[0]]])
            .collect();
        let views =
            [View { azimuth_deg: -60.0, elevation_deg: 30.0 }, View { azimuth_deg: 120.0, elevation_deg: -30.0 }];
        let pic = MeshPicture {
            title: "icosphere(3) coloured by z",
            value_label: "z",
            positions: &m.positions,
            faces: &m.faces,
            face_values: &values,
            range: None,
            views: &views,
            outline: outline.then_some(&edges[..]),
        };
        let png = dir.join(name);
        write_mesh_picture(&pic, &png).unwrap();
        png
    }

    #[test]
    fn mesh_picture_writes_png() {
        let dir = tempfile::tempdir().unwrap();
        let png = sphere_picture(dir.path(), "s.png", false, true);
        let bytes = std::fs::read(&png).unwrap();
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n") && bytes.len() > 1000);
        // A constant value (degenerate range) draws too.
        let png = sphere_picture(dir.path(), "c.png", true, false);
        assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
        if let Ok(d) = std::env::var("COSMA_PLOT_DIR") {
            sphere_picture(Path::new(&d), "sphere.png", false, true);
            sphere_picture(Path::new(&d), "constant.png", true, false);
        }
    }

    #[test]
    fn mesh_picture_rejects_bad_input() {
        let m = crate::mesh::shapes::icosphere(1);
        let views = [FRONT];
        let values = vec![0.0; m.faces.len() - 1];
        let pic = MeshPicture {
            title: "t",
            value_label: "v",
            positions: &m.positions,
            faces: &m.faces,
            face_values: &values,
            range: None,
            views: &views,
            outline: None,
        };
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("x.png");
        let e = write_mesh_picture(&pic, &png).unwrap_err();
        assert!(
            matches!(e, PlotError::LengthMismatch { left_len, right_len, .. } if left_len == 79 && right_len == 80),
            "{e}"
        );
        assert!(e.to_string().contains("79") && e.to_string().contains("80"));
        let values = vec![0.0; m.faces.len()];
        let pic = MeshPicture { face_values: &values, views: &[], ..pic };
        assert!(matches!(write_mesh_picture(&pic, &png), Err(PlotError::Empty(_))));
        let bad_edges = [[0, 10_000]];
        let pic = MeshPicture { views: &views, outline: Some(&bad_edges), ..pic };
        assert!(matches!(write_mesh_picture(&pic, &png), Err(PlotError::IndexOutOfRange { vertex: 10_000, .. })));
        let pic = MeshPicture { faces: &[], face_values: &[], outline: None, ..pic };
        assert!(matches!(write_mesh_picture(&pic, &png), Err(PlotError::Empty(_))));
        assert!(!png.exists());
    }
}
