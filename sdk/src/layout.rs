//! The latent's layout: which columns of z (and z_pred, which has the same
//! layout) are continuous and which are the one-hot classes of categorical
//! variables, as the world model's manifest declares its latent parts.
//!
//! A surrogate that knows it can treat the categorical columns as what they
//! are (0/1 values, one class active per group) instead of as Gaussian
//! coordinates. A latent without a declared layout is one continuous part.

use serde::{Deserialize, Serialize};

/// What one part of the latent holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum PartKind {
    Continuous,
    /// `groups` categorical variables of `classes` classes each, one-hot or
    /// as probabilities, group-major (`groups * classes` columns).
    Categorical {
        groups: usize,
        classes: usize,
    },
}

/// One named part: columns `offset..offset + width` of z.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LatentPart {
    pub name: String,
    pub offset: usize,
    pub width: usize,
    #[serde(flatten)]
    pub kind: PartKind,
}

/// The parts of z in order; they tile `0..dz` without gaps.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatentLayout {
    pub parts: Vec<LatentPart>,
}

impl LatentLayout {
    /// Checks that the parts tile `0..dz` in order, that none is empty, and
    /// that each categorical part has `groups * classes` columns.
    pub fn new(parts: Vec<LatentPart>) -> Result<LatentLayout, String> {
        let mut next = 0usize;
        for p in &parts {
            if p.offset != next {
                return Err(format!(
                    "part `{}` starts at column {} but the parts before it end at {next}",
                    p.name, p.offset
                ));
            }
            if p.width == 0 {
                return Err(format!("part `{}` has no columns", p.name));
            }
            if let PartKind::Categorical { groups, classes } = p.kind {
                if groups == 0 || classes < 2 || groups.checked_mul(classes) != Some(p.width) {
                    return Err(format!(
                        "categorical part `{}` has {} columns, which is not {groups} groups of \
                         {classes} classes (at least 2)",
                        p.name, p.width
                    ));
                }
            }
            next = next
                .checked_add(p.width)
                .ok_or_else(|| format!("part `{}`: the widths overflow", p.name))?;
        }
        if parts.is_empty() {
            return Err("a layout needs at least one part".into());
        }
        Ok(LatentLayout { parts })
    }

    /// Parses the JSON form (`{"parts": [{"name", "offset", "width", "kind",
    /// "groups", "classes"}]}`) and checks it as [`new`](Self::new) does.
    pub fn from_json(text: &str) -> Result<LatentLayout, String> {
        let raw: LatentLayout = serde_json::from_str(text).map_err(|e| e.to_string())?;
        LatentLayout::new(raw.parts)
    }

    /// One continuous part `z` of `dz` columns: what a latent without a
    /// declared layout is taken to be.
    pub fn continuous(dz: usize) -> LatentLayout {
        LatentLayout {
            parts: vec![LatentPart {
                name: "z".into(),
                offset: 0,
                width: dz,
                kind: PartKind::Continuous,
            }],
        }
    }

    pub fn dz(&self) -> usize {
        self.parts.last().map_or(0, |p| p.offset + p.width)
    }

    /// True when no part is categorical.
    pub fn is_continuous(&self) -> bool {
        self.parts.iter().all(|p| p.kind == PartKind::Continuous)
    }

    /// Per column of z: whether it is a class of a categorical part.
    pub fn categorical_columns(&self) -> Vec<bool> {
        self.parts
            .iter()
            .flat_map(|p| {
                std::iter::repeat_n(matches!(p.kind, PartKind::Categorical { .. }), p.width)
            })
            .collect()
    }

    /// Whether two layouts describe the same columns the same way; names do
    /// not count, and adjacent continuous parts are one.
    pub fn same_structure(&self, other: &LatentLayout) -> bool {
        self.structure() == other.structure()
    }

    fn structure(&self) -> Vec<(PartKind, usize)> {
        let mut out: Vec<(PartKind, usize)> = Vec::new();
        for p in &self.parts {
            match out.last_mut() {
                Some((PartKind::Continuous, w)) if p.kind == PartKind::Continuous => *w += p.width,
                _ => out.push((p.kind, p.width)),
            }
        }
        out
    }
}

impl std::fmt::Display for LatentLayout {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let parts: Vec<String> = self
            .parts
            .iter()
            .map(|p| match p.kind {
                PartKind::Continuous => format!("{} [{}] continuous", p.name, p.width),
                PartKind::Categorical { groups, classes } => {
                    format!("{} [{groups} x {classes}] categorical", p.name)
                }
            })
            .collect();
        f.write_str(&parts.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn part(name: &str, offset: usize, width: usize, kind: PartKind) -> LatentPart {
        LatentPart {
            name: name.into(),
            offset,
            width,
            kind,
        }
    }

    #[test]
    fn parts_must_tile_the_latent() {
        let cat = PartKind::Categorical {
            groups: 2,
            classes: 3,
        };
        let ok = LatentLayout::new(vec![
            part("deter", 0, 4, PartKind::Continuous),
            part("stoch", 4, 6, cat),
        ])
        .unwrap();
        assert_eq!(ok.dz(), 10);
        assert_eq!(ok.categorical_columns().iter().filter(|c| **c).count(), 6);
        assert!(LatentLayout::new(vec![part("a", 1, 4, PartKind::Continuous)]).is_err());
        assert!(LatentLayout::new(vec![part("s", 0, 5, cat)]).is_err());
        assert!(LatentLayout::new(vec![]).is_err());
    }

    #[test]
    fn structure_ignores_names_and_merges_continuous_parts() {
        let split = LatentLayout::new(vec![
            part("a", 0, 2, PartKind::Continuous),
            part("b", 2, 3, PartKind::Continuous),
        ])
        .unwrap();
        assert!(split.same_structure(&LatentLayout::continuous(5)));
        assert!(!split.same_structure(&LatentLayout::continuous(6)));
        let cat = LatentLayout::new(vec![part(
            "s",
            0,
            6,
            PartKind::Categorical {
                groups: 2,
                classes: 3,
            },
        )])
        .unwrap();
        assert!(!cat.same_structure(&LatentLayout::continuous(6)));
    }

    #[test]
    fn json_round_trip() {
        let l = LatentLayout::new(vec![
            part("deter", 0, 4, PartKind::Continuous),
            part(
                "stoch",
                4,
                6,
                PartKind::Categorical {
                    groups: 2,
                    classes: 3,
                },
            ),
        ])
        .unwrap();
        let text = serde_json::to_string(&l).unwrap();
        assert!(text.contains(r#""kind":"categorical","groups":2,"classes":3"#));
        assert_eq!(LatentLayout::from_json(&text).unwrap(), l);
        let gap = text.replace(r#""offset":4"#, r#""offset":5"#);
        assert!(LatentLayout::from_json(&gap)
            .unwrap_err()
            .contains("starts at column 5"));
    }
}
