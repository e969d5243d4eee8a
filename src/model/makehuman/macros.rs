//! MakeHuman's macro parameters (gender, age, muscle, weight, height,
//! proportions, race) and the rule that turns them into weighted macro
//! targets, as MPFB2's target service does: each variable is split into
//! weights of its neighbouring named values by the `parts` of
//! `targets/macrodetails/macro.json` (linear inside a part, rounded to 4
//! decimals), and each combined target's weight is the product of its
//! components' weights; combinations below 0.01 are dropped.

use std::path::Path;

use serde::Serialize;

use crate::error::{Error, Result};

/// The macro parameters of one MakeHuman body, each in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Macros {
    /// 0 female, 1 male.
    pub gender: f64,
    /// 0 = 1 year, 0.1875 = 11, 0.5 = 25, 1 = 90 years.
    pub age: f64,
    /// Muscularity.
    pub muscle: f64,
    /// Body mass.
    pub weight: f64,
    /// Height; 0.49–0.51 is neutral.
    pub height: f64,
    /// Body proportions: below 0.5 uncommon, above 0.5 ideal.
    pub proportions: f64,
    /// African, Asian, Caucasian shares (sum 1).
    pub race: [f64; 3],
}

impl Default for Macros {
    /// MakeHuman's default human: every variable at 0.5, races equal.
    fn default() -> Self {
        Macros {
            gender: 0.5,
            age: 0.5,
            muscle: 0.5,
            weight: 0.5,
            height: 0.5,
            proportions: 0.5,
            race: [1.0 / 3.0; 3],
        }
    }
}

const RACES: [&str; 3] = ["african", "asian", "caucasian"];

/// One interval of a macro variable and the named values at its ends
/// ("" for the neutral end, which has no target).
#[derive(Debug, Clone, PartialEq)]
struct Part {
    lowest: f64,
    highest: f64,
    low: String,
    high: String,
}

/// The parsed `macro.json`.
#[derive(Debug, Clone)]
pub(crate) struct MacroRules {
    gender: Vec<Part>,
    age: Vec<Part>,
    muscle: Vec<Part>,
    weight: Vec<Part>,
    height: Vec<Part>,
    proportions: Vec<Part>,
}

impl MacroRules {
    /// Read `targets/macrodetails/macro.json`.
    pub fn read(path: &Path) -> Result<MacroRules> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let json: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::Corrupt {
            path: path.to_path_buf(),
            format: "JSON",
            detail: e.to_string(),
        })?;
        let var = |name: &str| -> Result<Vec<Part>> {
            let key = format!("macrotargets.{name}.parts");
            let parts = json
                .get("macrotargets")
                .and_then(|m| m.get(name))
                .and_then(|m| m.get("parts"))
                .and_then(|p| p.as_array())
                .ok_or_else(|| Error::MissingKey {
                    path: path.to_path_buf(),
                    key: key.clone(),
                    expected: "an array of {lowest, highest, low, high}".into(),
                })?;
            parts
                .iter()
                .map(|p| {
                    let num = |k: &str| p.get(k).and_then(|v| v.as_f64());
                    let txt = |k: &str| p.get(k).and_then(|v| v.as_str()).map(str::to_string);
                    match (num("lowest"), num("highest"), txt("low"), txt("high")) {
                        (Some(lowest), Some(highest), Some(low), Some(high))
                            if highest > lowest =>
                        {
                            Ok(Part {
                                lowest,
                                highest,
                                low,
                                high,
                            })
                        }
                        _ => Err(Error::bad(
                            path,
                            &key,
                            "parts with numbers lowest < highest and strings low, high",
                            p.to_string(),
                        )),
                    }
                })
                .collect()
        };
        Ok(MacroRules {
            gender: var("gender")?,
            age: var("age")?,
            muscle: var("muscle")?,
            weight: var("weight")?,
            height: var("height")?,
            proportions: var("proportions")?,
        })
    }

    /// The weighted target stack of `m`: target paths relative to the
    /// `targets/` folder (without `.target.gz`) and their weights.
    pub fn stack(&self, m: &Macros) -> Vec<(String, f64)> {
        const CUTOFF: f64 = 0.01;
        let gender = components(&self.gender, m.gender);
        let age = components(&self.age, m.age);
        let muscle = components(&self.muscle, m.muscle);
        let weight = components(&self.weight, m.weight);
        let height = components(&self.height, m.height);
        let proportions = components(&self.proportions, m.proportions);
        let mut out = Vec::new();
        for (race, &rw) in RACES.iter().zip(&m.race) {
            if rw <= 1e-4 {
                continue;
            }
            for (a, aw) in &age {
                for (g, gw) in &gender {
                    let w = rw * gw * aw;
                    if w > CUTOFF {
                        out.push((format!("macrodetails/{race}-{g}-{a}"), w));
                    }
                }
            }
        }
        let mut gamw = Vec::new();
        for (g, gw) in &gender {
            for (a, aw) in &age {
                for (mu, mw) in &muscle {
                    for (we, ww) in &weight {
                        gamw.push((format!("{g}-{a}-{mu}-{we}"), gw * aw * mw * ww));
                    }
                }
            }
        }
        for (name, w) in &gamw {
            if *w > CUTOFF {
                out.push((format!("macrodetails/universal-{name}"), *w));
            }
        }
        for (extra, folder) in [(&height, "height"), (&proportions, "proportions")] {
            for (name, w) in &gamw {
                for (e, ew) in extra {
                    if w * ew > CUTOFF {
                        out.push((format!("macrodetails/{folder}/{name}-{e}"), w * ew));
                    }
                }
            }
        }
        out
    }

    /// True when every variable whose targets carry the body (gender, age,
    /// muscle, weight) falls inside one of its parts; macro.json leaves
    /// hair-thin gaps between parts (e.g. 0.49998..0.49999) where MPFB2
    /// would load no target at all.
    pub fn covers(&self, m: &Macros) -> bool {
        [
            (&self.gender, m.gender),
            (&self.age, m.age),
            (&self.muscle, m.muscle),
            (&self.weight, m.weight),
        ]
        .iter()
        .all(|(parts, v)| !components(parts, *v).is_empty())
    }
}

/// Weights of the named values around `value` (MPFB2's interpolation).
fn components(parts: &[Part], value: f64) -> Vec<(String, f64)> {
    let mut out = Vec::new();
    for p in parts {
        if p.lowest < value && value < p.highest {
            let t = (value - p.lowest) / (p.highest - p.lowest);
            if !p.low.is_empty() {
                out.push((p.low.clone(), round4(1.0 - t)));
            }
            if !p.high.is_empty() {
                out.push((p.high.clone(), round4(t)));
            }
        }
    }
    out
}

fn round4(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

/// splitmix64: a tiny, well-mixed generator; the same seed always gives
/// the same bodies on every platform.
#[derive(Debug, Clone)]
pub(crate) struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator started at `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal (Box–Muller, one value per call).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // (0, 1]: ln is finite
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// The distribution the shape space is learned from (documented in
/// samples/README.md): adults of any gender, ancestry mix and build.
pub(crate) fn sample_macros(rng: &mut SplitMix64) -> Macros {
    let clamp = |x: f64| x.clamp(0.0, 1.0);
    let gender = rng.uniform();
    // 0.5..0.75 is 25 to 57 years on MakeHuman's age scale (below 0.5 the
    // child targets mix in: a 19-year-old is 40 % child shape).
    let age = 0.5 + 0.25 * rng.uniform();
    let muscle = rng.uniform();
    let weight = rng.uniform();
    // The height target is strong (0.8 gives 2.08 m): sd 0.06 is about
    // 8 cm of stature, the spread of adults of one sex.
    let height = clamp(0.5 + 0.06 * rng.normal());
    let proportions = clamp(0.5 + 0.15 * rng.normal());
    // Flat Dirichlet over the three ancestry shares.
    let e = [0, 1, 2].map(|_| -(1.0 - rng.uniform()).ln());
    let sum: f64 = e.iter().sum();
    let race = e.map(|x| x / sum);
    Macros {
        gender,
        age,
        muscle,
        weight,
        height,
        proportions,
        race,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn part(lowest: f64, highest: f64, low: &str, high: &str) -> Part {
        Part {
            lowest,
            highest,
            low: low.into(),
            high: high.into(),
        }
    }

    #[test]
    fn components_interpolate_inside_the_part_and_skip_neutral_ends() {
        let parts = vec![
            part(-0.01, 0.49, "minheight", ""),
            part(0.51, 1.01, "", "maxheight"),
        ];
        let c = components(&parts, 0.755);
        assert_eq!(c, vec![("maxheight".to_string(), 0.49)]);
        assert!(components(&parts, 0.5).is_empty());
    }

    #[test]
    fn splitmix_is_reproducible_and_uniform_in_unit_interval() {
        let mut a = SplitMix64::new(7);
        let mut b = SplitMix64::new(7);
        let xs: Vec<f64> = (0..1000).map(|_| a.uniform()).collect();
        let ys: Vec<f64> = (0..1000).map(|_| b.uniform()).collect();
        assert_eq!(xs, ys);
        assert!(xs.iter().all(|x| (0.0..1.0).contains(x)));
        let mean = xs.iter().sum::<f64>() / 1000.0;
        assert!((mean - 0.5).abs() < 0.05, "{mean}");
    }
}
