//! Number and array formatting for `.usda`: shortest round-trip decimals,
//! so the text reads back to the very floats that were written.

use std::fmt::Write;

use nalgebra::{UnitQuaternion, Vector3};

/// Text being built; writing to a `String` cannot fail.
pub struct Text {
    /// The text so far.
    pub s: String,
    indent: usize,
}

impl Text {
    /// Empty text.
    pub fn new() -> Text {
        Text {
            s: String::new(),
            indent: 0,
        }
    }

    /// One indented line.
    pub fn line(&mut self, l: &str) {
        for _ in 0..self.indent {
            self.s.push_str("    ");
        }
        self.s.push_str(l);
        self.s.push('\n');
    }

    /// Start of a line (indent only), for values appended with the push methods.
    pub fn start(&mut self, l: &str) {
        for _ in 0..self.indent {
            self.s.push_str("    ");
        }
        self.s.push_str(l);
    }

    /// End the current line.
    pub fn end(&mut self, l: &str) {
        self.s.push_str(l);
        self.s.push('\n');
    }

    /// `l` then indent one level (for `{` and `(`).
    pub fn open(&mut self, l: &str) {
        self.line(l);
        self.indent += 1;
    }

    /// Outdent one level, then `l`.
    pub fn close(&mut self, l: &str) {
        self.indent = self.indent.saturating_sub(1);
        self.line(l);
    }

    /// A float (f32 shortest round trip).
    pub fn f32(&mut self, x: f32) {
        // Rust prints shortest round-trip decimals, no exponent.
        let _ = write!(self.s, "{x}");
    }

    /// A double (f64 shortest round trip).
    pub fn f64(&mut self, x: f64) {
        let _ = write!(self.s, "{x}");
    }

    /// `[a, b, ...]` of floats.
    pub fn f32_array(&mut self, v: impl IntoIterator<Item = f32>) {
        self.s.push('[');
        for (i, x) in v.into_iter().enumerate() {
            if i > 0 {
                self.s.push_str(", ");
            }
            self.f32(x);
        }
        self.s.push(']');
    }

    /// `[a, b, ...]` of doubles.
    pub fn f64_array(&mut self, v: impl IntoIterator<Item = f64>) {
        self.s.push('[');
        for (i, x) in v.into_iter().enumerate() {
            if i > 0 {
                self.s.push_str(", ");
            }
            self.f64(x);
        }
        self.s.push(']');
    }

    /// `[a, b, ...]` of integers.
    pub fn int_array(&mut self, v: impl IntoIterator<Item = u64>) {
        self.s.push('[');
        for (i, x) in v.into_iter().enumerate() {
            if i > 0 {
                self.s.push_str(", ");
            }
            let _ = write!(self.s, "{x}");
        }
        self.s.push(']');
    }

    /// `[(x, y, z), ...]`.
    pub fn vec3_array<'a>(&mut self, v: impl IntoIterator<Item = &'a [f32; 3]>) {
        self.s.push('[');
        for (i, p) in v.into_iter().enumerate() {
            if i > 0 {
                self.s.push_str(", ");
            }
            self.tuple_f32(p);
        }
        self.s.push(']');
    }

    /// `(a, b, ...)` of floats.
    pub fn tuple_f32(&mut self, v: &[f32]) {
        self.s.push('(');
        for (i, &x) in v.iter().enumerate() {
            if i > 0 {
                self.s.push_str(", ");
            }
            self.f32(x);
        }
        self.s.push(')');
    }

    /// `[(...), ...]` of 4×4 matrices `[R | t]` in USD's row-vector layout
    /// (rows are the images of the axes, translation in the last row).
    pub fn matrix_array(
        &mut self,
        m: impl IntoIterator<Item = (UnitQuaternion<f64>, Vector3<f64>)>,
    ) {
        self.s.push('[');
        for (i, (r, t)) in m.into_iter().enumerate() {
            if i > 0 {
                self.s.push_str(", ");
            }
            self.matrix(&r, &t);
        }
        self.s.push(']');
    }

    /// One 4×4 matrix `[R | t]`, row-vector layout.
    pub fn matrix(&mut self, r: &UnitQuaternion<f64>, t: &Vector3<f64>) {
        let m = r.to_rotation_matrix();
        self.s.push('(');
        for row in 0..3 {
            // Row `row` of the USD matrix is column `row` of the column-vector rotation.
            let c = m.matrix().column(row);
            let _ = write!(self.s, "({}, {}, {}, 0), ", c[0], c[1], c[2]);
        }
        let _ = write!(self.s, "({}, {}, {}, 1))", t.x, t.y, t.z);
    }

    /// A `quatf` in USD's text order `(real, i, j, k)`.
    pub fn quatf(&mut self, q: [f64; 4]) {
        let [x, y, z, w] = q;
        let _ = write!(
            self.s,
            "({}, {}, {}, {})",
            w as f32, x as f32, y as f32, z as f32
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_round_trip_through_their_text() {
        let mut t = Text::new();
        let xs = [0.1f32, -1.0e-7, 123456.79, 1.0 / 3.0, -0.0];
        t.f32_array(xs);
        let body = t.s.trim_start_matches('[').trim_end_matches(']');
        let back: Vec<f32> = body.split(", ").map(|s| s.parse().unwrap()).collect();
        assert_eq!(back, xs);
        assert!(!t.s.contains('e'), "{}", t.s);
    }

    #[test]
    fn matrix_puts_translation_in_the_last_row_and_rotation_rows_as_axis_images() {
        let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
        let mut t = Text::new();
        t.matrix(&q, &Vector3::new(1.0, 2.0, 3.0));
        let nums: Vec<f64> =
            t.s.replace(['(', ')'], "")
                .split(", ")
                .map(|s| s.trim().parse().unwrap())
                .collect();
        // Row-vector convention: p' = p · M, so row 0 is the image of +X (= +Y here).
        let x_image = [nums[0], nums[1], nums[2]];
        assert!((x_image[0]).abs() < 1e-15 && (x_image[1] - 1.0).abs() < 1e-15);
        assert_eq!(&nums[12..16], &[1.0, 2.0, 3.0, 1.0]);
    }
}
