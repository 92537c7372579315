//! The camera comparison over several worlds and seeds (`gazepilot sim --compare --seeds ...`):
//! one flight pair says little where the reactive policy is chaotic (a stall at a door turns a
//! ratio upside down), so the sweep reports every pair and the median ratios per world.

use serde::Serialize;

use super::runner::SimSummary;

/// One world and seed flown with both cameras.
#[derive(Debug, Clone, Serialize)]
pub struct ComparedPair {
    pub world: String,
    pub seed: u64,
    #[serde(rename = "static")]
    pub stat: SimSummary,
    pub active: SimSummary,
}

impl ComparedPair {
    /// Active over static fixation-grid voxels (infinite when static saw none).
    pub fn fixation_ratio(&self) -> f64 {
        ratio(self.active.fixation_voxels, self.stat.fixation_voxels)
    }

    /// Active over static voxels of the full grid.
    pub fn total_ratio(&self) -> f64 {
        ratio(self.active.voxels_total, self.stat.voxels_total)
    }

    /// The 360-degree oracle along the static camera's path over the static camera's voxels:
    /// the most that pointing the camera could have made of [`Self::total_ratio`] on that path
    /// (an active flight on another path, one that gets through a door the static one stops
    /// at, can pass it).
    pub fn oracle_ratio(&self) -> f64 {
        ratio(self.stat.oracle_voxels, self.stat.voxels_total)
    }

    /// Active over static known voxels.
    pub fn known_ratio(&self) -> f64 {
        ratio(self.active.known_voxels, self.stat.known_voxels)
    }
}

/// `a / b` for counts: infinite when only `b` is 0, 1 when both are.
pub fn ratio(a: usize, b: usize) -> f64 {
    let (a, b) = (a as f64, b as f64);
    if b > 0.0 {
        a / b
    } else if a > 0.0 {
        f64::INFINITY
    } else {
        1.0
    }
}

/// The median (mean of the middle two for an even count); `None` for no values.
pub fn median(values: &mut [f64]) -> Option<f64> {
    values.sort_by(f64::total_cmp);
    (!values.is_empty()).then(|| crate::stats::percentile(values, 50.0))
}

/// Comma-separated items, trimmed, none empty: `"1, 2,3"` -> `["1", "2", "3"]`.
pub fn parse_list(text: &str, what: &str) -> Result<Vec<String>, String> {
    let items: Vec<String> = text.split(',').map(|s| s.trim().to_string()).collect();
    if items.iter().any(String::is_empty) {
        return Err(format!(
            "{what} = {text:?}: expected a comma-separated list with no empty item, e.g. 1,2,3"
        ));
    }
    Ok(items)
}

/// A table of every pair, then the median ratios per world and over all pairs.
pub fn format_sweep(pairs: &[ComparedPair]) -> String {
    let yes_no = |b: bool| if b { "yes" } else { "no" };
    let mut out = format!(
        "{:<10} {:>5}  {:>11}  {:>10}  {:>15}  {:>6}  {:>15}  {:>6}  {:>15}  {:>6}  {:>17}  {:>6}\n",
        "world",
        "seed",
        "goal s / a",
        "coll s / a",
        "voxels s / a",
        "a / s",
        "oracle s / a",
        "o / s",
        "fixation s / a",
        "a / s",
        "known s / a",
        "a / s"
    );
    for p in pairs {
        out += &format!(
            "{:<10} {:>5}  {:>11}  {:>10}  {:>15}  {:>5.2}x  {:>15}  {:>5.2}x  {:>15}  {:>5.2}x  {:>17}  {:>5.2}x\n",
            p.world,
            p.seed,
            format!(
                "{} / {}",
                yes_no(p.stat.goal_reached),
                yes_no(p.active.goal_reached)
            ),
            format!("{} / {}", p.stat.collisions, p.active.collisions),
            format!("{} / {}", p.stat.voxels_total, p.active.voxels_total),
            p.total_ratio(),
            format!("{} / {}", p.stat.oracle_voxels, p.active.oracle_voxels),
            p.oracle_ratio(),
            format!("{} / {}", p.stat.fixation_voxels, p.active.fixation_voxels),
            p.fixation_ratio(),
            format!("{} / {}", p.stat.known_voxels, p.active.known_voxels),
            p.known_ratio(),
        );
    }
    out += "oracle: the 360-degree oracle along each camera's path; o / s: the static path's \
            over the static camera's voxels, the most that pointing the camera could gain on that \
            path (an active flight that gets farther can pass it)\n";
    let mut worlds: Vec<&str> = pairs.iter().map(|p| p.world.as_str()).collect();
    worlds.dedup();
    let mut groups: Vec<(String, Vec<&ComparedPair>)> = worlds
        .iter()
        .map(|w| {
            (
                w.to_string(),
                pairs.iter().filter(|p| p.world == *w).collect(),
            )
        })
        .collect();
    if worlds.len() > 1 {
        groups.push(("all".into(), pairs.iter().collect()));
    }
    out += "\nmedian ratios (pairs where active saw more fixation voxels)\n";
    for (name, group) in groups {
        let median_of = |figure: fn(&ComparedPair) -> f64| {
            let mut values: Vec<f64> = group.iter().map(|p| figure(p)).collect();
            median(&mut values).unwrap_or(f64::NAN)
        };
        let total = median_of(ComparedPair::total_ratio);
        let oracle = median_of(ComparedPair::oracle_ratio);
        let fixation = median_of(ComparedPair::fixation_ratio);
        let known = median_of(ComparedPair::known_ratio);
        let wins = group.iter().filter(|p| p.fixation_ratio() > 1.0).count();
        out += &format!(
            "{name:<10} voxels a / s {total:>5.2}x (oracle / s {oracle:>5.2}x)  \
             fixation voxels a / s {fixation:>5.2}x  known voxels a / s {known:>5.2}x  \
             ({wins} of {})\n",
            group.len()
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&mut []), None);
        // A static camera that saw nothing gives an infinite ratio.
        assert_eq!(median(&mut [f64::INFINITY, 1.0, 3.0]), Some(3.0));
        assert_eq!(median(&mut [f64::INFINITY, 1.0]), Some(f64::INFINITY));
    }

    #[test]
    fn ratio_names_a_blind_static_camera_infinite() {
        assert_eq!(ratio(10, 5), 2.0);
        assert_eq!(ratio(3, 0), f64::INFINITY);
        assert_eq!(ratio(0, 0), 1.0);
    }

    #[test]
    fn lists_are_split_trimmed_and_empty_items_rejected() {
        assert_eq!(parse_list("1, 2,3", "--seeds").unwrap(), ["1", "2", "3"]);
        let err = parse_list("1,,3", "--seeds").unwrap_err();
        assert!(err.contains("--seeds = \"1,,3\""), "{err}");
    }
}
