//! How a raw proprioceptive state becomes the policy's input ([`StateCoding`]): standardized
//! components, angles as their sine and cosine.

/// How a raw proprioceptive state becomes the policy's input: each component standardized
/// by the dataset's statistics, except angles (components named roll, pitch or yaw), which
/// enter as their sine and cosine. An end effector pointing down has its roll at ±π, and a
/// standardized angle makes -π and π opposite inputs for the same pose.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StateCoding {
    /// Per-component mean (empty: the policy sees no state).
    pub mean: Vec<f32>,
    /// Per-component standard deviation.
    pub std: Vec<f32>,
    /// Per component: an angle, coded as (sin, cos).
    pub angles: Vec<bool>,
}

impl StateCoding {
    /// The coding of a state whose components have `names` (none: no angles).
    #[must_use]
    pub fn new(mean: Vec<f32>, std: Vec<f32>, names: Option<&[String]>) -> Self {
        let angles = (0..mean.len())
            .map(|i| names.and_then(|n| n.get(i)).is_some_and(|n| is_angle(n)))
            .collect();
        StateCoding { mean, std, angles }
    }

    /// Width of the coded state.
    #[must_use]
    pub fn width(&self) -> usize {
        self.mean.len() + self.angles.iter().filter(|a| **a).count()
    }

    /// Appends the coding of `raw` (missing components read as 0).
    pub fn encode(&self, raw: &[f32], out: &mut Vec<f32>) {
        for (i, (m, s)) in self.mean.iter().zip(&self.std).enumerate() {
            let v = raw.get(i).copied().unwrap_or(0.0);
            if self.angles.get(i).copied().unwrap_or(false) {
                out.extend([v.sin(), v.cos()]);
            } else {
                out.push((v - m) / s);
            }
        }
    }
}

/// Whether a state component's name says it is an angle: its last word is roll, pitch or
/// yaw (`roll`, `eef_yaw`, `wrist.pitch`).
fn is_angle(name: &str) -> bool {
    let last = name
        .rsplit(|c: char| !c.is_ascii_alphanumeric())
        .next()
        .unwrap_or("")
        .to_ascii_lowercase();
    matches!(last.as_str(), "roll" | "pitch" | "yaw")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_are_told_by_their_names_and_coded_so_that_minus_pi_is_pi() {
        let names: Vec<String> = ["x", "eef_roll", "wrist.Pitch", "yaw", "gripper", "yawn"]
            .iter()
            .map(|s| (*s).to_owned())
            .collect();
        let c = StateCoding::new(vec![0.0; 6], vec![2.0; 6], Some(&names));
        assert_eq!(c.angles, [false, true, true, true, false, false]);
        assert_eq!(c.width(), 9);
        let code = |roll: f32| {
            let mut out = Vec::new();
            c.encode(&[1.0, roll, 0.0, 0.0, 0.5, 4.0], &mut out);
            out
        };
        let (a, b) = (code(std::f32::consts::PI), code(-std::f32::consts::PI));
        assert!(
            a.iter().zip(&b).all(|(u, v)| (u - v).abs() < 1e-5),
            "{a:?} {b:?}"
        );
        // Standardized components stay standardized: (1 - 0) / 2, (0.5 - 0) / 2, 4 / 2.
        assert_eq!((a[0], a[7], a[8]), (0.5, 0.25, 2.0));
        assert!(StateCoding::new(vec![0.0; 2], vec![1.0; 2], None).angles == [false, false]);
    }
}
