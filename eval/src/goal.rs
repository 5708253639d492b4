//! A task's BDDL goal, compiled by the exporter into checks on MuJoCo quantities (body and site
//! poses, contacts, joint positions), and their evaluation. eval/EXPORT.md gives each formula.

use serde::{Deserialize, Serialize};

/// One node of a compiled goal.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(tag = "op", rename_all = "snake_case")]
pub enum Goal {
    /// All children hold.
    And {
        /// The children.
        args: Vec<Goal>,
    },
    /// Some child holds.
    Or {
        /// The children.
        args: Vec<Goal>,
    },
    /// The child does not hold.
    Not {
        /// The child (one element).
        args: Vec<Goal>,
    },
    /// Always true (e.g. a contact with a site region, which LIBERO does not check).
    True {
        /// What this stands for.
        #[serde(default)]
        desc: String,
    },
    /// Some active contact joins a geom of `geoms_a` and one of `geoms_b` (either order).
    Contact {
        /// First geom set.
        geoms_a: Vec<usize>,
        /// Second geom set.
        geoms_b: Vec<usize>,
        /// What this stands for.
        #[serde(default)]
        desc: String,
    },
    /// `z(lower_body) ≤ z(upper_body)` (body frame origins).
    BodyAbove {
        /// The body that must be lower.
        lower_body: usize,
        /// The body that must be higher.
        upper_body: usize,
        /// What this stands for.
        #[serde(default)]
        desc: String,
    },
    /// The bodies' horizontal distance is below `tol`.
    XyClose {
        /// First body.
        body_a: usize,
        /// Second body.
        body_b: usize,
        /// Strict upper bound (m).
        tol: f64,
        /// What this stands for.
        #[serde(default)]
        desc: String,
    },
    /// LIBERO's `SiteObject.under`: the body origin, in the site frame, lies above the site's
    /// top face by (size_z − 0.005, size_z + height) and inside its half-sizes in x and y.
    SiteUnder {
        /// The region site.
        site: usize,
        /// Its half-sizes.
        size: [f64; 3],
        /// The body tested.
        body: usize,
        /// Allowed height above the face.
        height: f64,
        /// How far below the face the body may be (LIBERO: 0.005).
        #[serde(default = "default_z_low_margin")]
        z_low_margin: f64,
        /// Whether the offset is rotated by the transposed site matrix (else by the matrix itself).
        #[serde(default)]
        xmat_transposed: bool,
        /// What this stands for.
        #[serde(default)]
        desc: String,
    },
    /// LIBERO's `SiteObject.in_box`: the body origin inside the site's box rotated to world axes
    /// (`|R·size|`), the lower z bound lowered by `z_margin`.
    SiteInBox {
        /// The region site.
        site: usize,
        /// Its half-sizes.
        size: [f64; 3],
        /// The body tested.
        body: usize,
        /// Extra depth below the box.
        z_margin: f64,
        /// What this stands for.
        #[serde(default)]
        desc: String,
    },
    /// A joint-position threshold over one or several joints.
    Joint {
        /// qpos addresses of the joints.
        qpos_addrs: Vec<usize>,
        /// Whether any or all joints must pass.
        quant: Quant,
        /// The comparison `qpos CMP value`.
        cmp: Cmp,
        /// The threshold.
        value: f64,
        /// What this stands for.
        #[serde(default)]
        desc: String,
    },
    /// `z(body) ≥ value`.
    BodyZGe {
        /// The body.
        body: usize,
        /// Height (m).
        value: f64,
        /// What this stands for.
        #[serde(default)]
        desc: String,
    },
}

/// Quantifier over joints.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Quant {
    /// At least one joint.
    Any,
    /// Every joint.
    All,
}

/// Comparison of a joint position with a threshold.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Cmp {
    /// `<`
    Lt,
    /// `≤`
    Le,
    /// `>`
    Gt,
    /// `≥`
    Ge,
}

/// What a goal check reads from the simulation after `mj_forward`.
pub trait GoalState {
    /// World position of a body frame.
    fn body_pos(&self, body: usize) -> [f64; 3];
    /// World position of a site.
    fn site_pos(&self, site: usize) -> [f64; 3];
    /// World orientation of a site, row-major.
    fn site_mat(&self, site: usize) -> [f64; 9];
    /// `qpos[addr]`.
    fn qpos(&self, addr: usize) -> f64;
    /// The active contacts' geom pairs.
    fn contacts(&self) -> Vec<(usize, usize)>;
}

/// Whether a contact between geoms `pair` joins a geom of `a` and one of `b` (either order).
pub(crate) fn joins((g1, g2): (usize, usize), a: &[usize], b: &[usize]) -> bool {
    (a.contains(&g1) && b.contains(&g2)) || (a.contains(&g2) && b.contains(&g1))
}

impl Goal {
    /// Evaluates the goal.
    pub fn holds(&self, s: &dyn GoalState) -> bool {
        match self {
            Goal::And { args } => args.iter().all(|g| g.holds(s)),
            Goal::Or { args } => args.iter().any(|g| g.holds(s)),
            Goal::Not { args } => !args.iter().all(|g| g.holds(s)),
            Goal::True { .. } => true,
            Goal::Contact {
                geoms_a, geoms_b, ..
            } => s
                .contacts()
                .into_iter()
                .any(|pair| joins(pair, geoms_a, geoms_b)),
            Goal::BodyAbove {
                lower_body,
                upper_body,
                ..
            } => s.body_pos(*lower_body)[2] <= s.body_pos(*upper_body)[2],
            Goal::XyClose {
                body_a,
                body_b,
                tol,
                ..
            } => {
                let (a, b) = (s.body_pos(*body_a), s.body_pos(*body_b));
                let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
                d < *tol
            }
            Goal::SiteUnder {
                site,
                size,
                body,
                height,
                z_low_margin,
                xmat_transposed,
                ..
            } => {
                let (p, m, o) = (s.site_pos(*site), s.site_mat(*site), s.body_pos(*body));
                let off = [o[0] - p[0], o[1] - p[1], o[2] - p[2]];
                let d = mat_vec(&m, &off, *xmat_transposed);
                size[2] - z_low_margin < d[2]
                    && d[2] < size[2] + height
                    && d[0].abs() < size[0]
                    && d[1].abs() < size[1]
            }
            Goal::SiteInBox {
                site,
                size,
                body,
                z_margin,
                ..
            } => {
                let (p, m, o) = (s.site_pos(*site), s.site_mat(*site), s.body_pos(*body));
                let half = mat_vec(&m, size, false).map(f64::abs);
                (0..3).all(|i| {
                    let lb = p[i] - half[i] - if i == 2 { *z_margin } else { 0.0 };
                    let ub = p[i] + half[i];
                    o[i] > lb && o[i] < ub
                })
            }
            Goal::Joint {
                qpos_addrs,
                quant,
                cmp,
                value,
                ..
            } => {
                let pass = |a: &usize| {
                    let q = s.qpos(*a);
                    match cmp {
                        Cmp::Lt => q < *value,
                        Cmp::Le => q <= *value,
                        Cmp::Gt => q > *value,
                        Cmp::Ge => q >= *value,
                    }
                };
                match quant {
                    Quant::Any => qpos_addrs.iter().any(pass),
                    Quant::All => qpos_addrs.iter().all(pass),
                }
            }
            Goal::BodyZGe { body, value, .. } => s.body_pos(*body)[2] >= *value,
        }
    }

    /// The leaves in depth-first order (the order of the exporter's per-leaf verdicts).
    pub fn leaves(&self) -> Vec<&Goal> {
        match self {
            Goal::And { args } | Goal::Or { args } | Goal::Not { args } => {
                args.iter().flat_map(Goal::leaves).collect()
            }
            leaf => vec![leaf],
        }
    }

    /// Every body, site and qpos index the goal reads, checked against the model's sizes.
    pub fn check_indices(
        &self,
        nbody: usize,
        nsite: usize,
        ngeom: usize,
        nq: usize,
    ) -> Result<(), String> {
        let bad = |what: &str, i: usize, n: usize| {
            Err(format!("{what} index {i} out of range (model has {n})"))
        };
        for leaf in self.leaves() {
            match leaf {
                Goal::Contact {
                    geoms_a, geoms_b, ..
                } => {
                    if let Some(&g) = geoms_a.iter().chain(geoms_b).find(|&&g| g >= ngeom) {
                        return bad("geom", g, ngeom);
                    }
                }
                Goal::BodyAbove {
                    lower_body: a,
                    upper_body: b,
                    ..
                }
                | Goal::XyClose {
                    body_a: a,
                    body_b: b,
                    ..
                } => {
                    for &x in [a, b] {
                        if x >= nbody {
                            return bad("body", x, nbody);
                        }
                    }
                }
                Goal::SiteUnder { site, body, .. } | Goal::SiteInBox { site, body, .. } => {
                    if *site >= nsite {
                        return bad("site", *site, nsite);
                    }
                    if *body >= nbody {
                        return bad("body", *body, nbody);
                    }
                }
                Goal::Joint { qpos_addrs, .. } => {
                    if let Some(&a) = qpos_addrs.iter().find(|&&a| a >= nq) {
                        return bad("qpos", a, nq);
                    }
                }
                Goal::BodyZGe { body, .. } if *body >= nbody => return bad("body", *body, nbody),
                _ => {}
            }
        }
        Ok(())
    }
}

fn default_z_low_margin() -> f64 {
    0.005
}

/// `m · v` (or `mᵀ · v`) for a row-major 3×3 matrix.
fn mat_vec(m: &[f64; 9], v: &[f64; 3], transposed: bool) -> [f64; 3] {
    std::array::from_fn(|r| {
        (0..3)
            .map(|c| if transposed { m[c * 3 + r] } else { m[r * 3 + c] } * v[c])
            .fold(0.0, |a, b| a + b)
    })
}
