//! The campaign spec (TOML): a base scenario, the controllers, one distribution per parameter
//! (a dotted scenario key), the success rule and a seed. Run `i` is a pure function of
//! (spec, seed, i): its parameters and its scenario seed come from a ChaCha stream of its own,
//! so any run can be redone alone, in any order, on any machine, and every controller meets
//! the same draw (common random numbers).

use anyhow::{bail, Context, Result};
use control_core::controller::ControllerKind;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution as _, StandardNormal};
use scenario::Scenario;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// How one parameter is drawn.
#[derive(Debug, Clone, PartialEq)]
pub enum Distribution {
    Fixed {
        value: toml::Value,
    },
    Uniform {
        low: f64,
        high: f64,
    },
    Normal {
        mean: f64,
        std: f64,
    },
    LogUniform {
        low: f64,
        high: f64,
    },
    Choice {
        values: Vec<toml::Value>,
    },
    /// A sweep: run `i` takes point `i mod steps` of `steps` evenly spaced from low to high.
    Grid {
        low: f64,
        high: f64,
        steps: u32,
    },
}

/// `[[parameters]]`: `key`, `dist` and the fields of that distribution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawParameter", into = "RawParameter")]
pub struct Parameter {
    /// A dotted scenario key, e.g. `motors.tau_up_s`, `truth.mass`, `aero.turbulence.severity`.
    pub key: String,
    pub dist: Distribution,
    /// Multiply the drawn value by this scenario key's base value (e.g. `vehicle.mass`: a draw
    /// of 1.2 is +20 %).
    pub relative_to: Option<String>,
}

/// The TOML form: every field any distribution has; unknown keys are refused, and so are the
/// fields the named distribution does not take.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawParameter {
    key: String,
    dist: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    value: Option<toml::Value>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    values: Option<Vec<toml::Value>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    low: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    high: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    mean: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    std: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    steps: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    relative_to: Option<String>,
}

const DISTRIBUTIONS: &str = "fixed, uniform, normal, log-uniform, choice, grid";

impl TryFrom<RawParameter> for Parameter {
    type Error = String;

    fn try_from(r: RawParameter) -> Result<Self, String> {
        let key = r.key.clone();
        let need = |name: &str, v: Option<f64>| {
            v.ok_or_else(|| format!("parameter `{key}`: dist = \"{}\" needs `{name}`", r.dist))
        };
        let given: Vec<&str> = [
            ("value", r.value.is_some()),
            ("values", r.values.is_some()),
            ("low", r.low.is_some()),
            ("high", r.high.is_some()),
            ("mean", r.mean.is_some()),
            ("std", r.std.is_some()),
            ("steps", r.steps.is_some()),
        ]
        .iter()
        .filter(|(_, g)| *g)
        .map(|(n, _)| *n)
        .collect();
        let (dist, takes): (Distribution, &[&str]) = match r.dist.as_str() {
            "fixed" => (
                Distribution::Fixed {
                    value: r.value.clone().ok_or_else(|| format!("parameter `{key}`: dist = \"fixed\" needs `value`"))?,
                },
                &["value"],
            ),
            "uniform" => (
                Distribution::Uniform {
                    low: need("low", r.low)?,
                    high: need("high", r.high)?,
                },
                &["low", "high"],
            ),
            "normal" => (
                Distribution::Normal {
                    mean: need("mean", r.mean)?,
                    std: need("std", r.std)?,
                },
                &["mean", "std"],
            ),
            "log-uniform" => (
                Distribution::LogUniform {
                    low: need("low", r.low)?,
                    high: need("high", r.high)?,
                },
                &["low", "high"],
            ),
            "choice" => (
                Distribution::Choice {
                    values: r.values.clone().ok_or_else(|| format!("parameter `{key}`: dist = \"choice\" needs `values`"))?,
                },
                &["values"],
            ),
            "grid" => (
                Distribution::Grid {
                    low: need("low", r.low)?,
                    high: need("high", r.high)?,
                    steps: r.steps.ok_or_else(|| format!("parameter `{key}`: dist = \"grid\" needs `steps`"))?,
                },
                &["low", "high", "steps"],
            ),
            other => {
                return Err(format!(
                    "parameter `{key}`: dist = \"{other}\" is not a distribution (allowed: {DISTRIBUTIONS})"
                ))
            }
        };
        if let Some(extra) = given.iter().find(|g| !takes.contains(g)) {
            return Err(format!(
                "parameter `{key}`: `{extra}` is not a field of dist = \"{}\" (it takes: {})",
                r.dist,
                takes.join(", ")
            ));
        }
        Ok(Parameter {
            key: r.key,
            dist,
            relative_to: r.relative_to,
        })
    }
}

impl From<Parameter> for RawParameter {
    fn from(p: Parameter) -> Self {
        let mut r = RawParameter {
            key: p.key,
            relative_to: p.relative_to,
            ..RawParameter::default()
        };
        match p.dist {
            Distribution::Fixed { value } => {
                r.dist = "fixed".into();
                r.value = Some(value);
            }
            Distribution::Uniform { low, high } => {
                r.dist = "uniform".into();
                (r.low, r.high) = (Some(low), Some(high));
            }
            Distribution::Normal { mean, std } => {
                r.dist = "normal".into();
                (r.mean, r.std) = (Some(mean), Some(std));
            }
            Distribution::LogUniform { low, high } => {
                r.dist = "log-uniform".into();
                (r.low, r.high) = (Some(low), Some(high));
            }
            Distribution::Choice { values } => {
                r.dist = "choice".into();
                r.values = Some(values);
            }
            Distribution::Grid { low, high, steps } => {
                r.dist = "grid".into();
                (r.low, r.high, r.steps) = (Some(low), Some(high), Some(steps));
            }
        }
        r
    }
}

/// A run succeeds when the vehicle is not lost, never touched the ground, and its largest
/// position error against the reference χ1 stays below `max_error_m`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SuccessRule {
    pub max_error_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    pub name: String,
    /// Path of the base scenario (relative to the spec file), or `paper` for the embedded one.
    pub base: String,
    pub controllers: Vec<String>,
    pub seed: u64,
    /// Runs when `--runs` is not given.
    #[serde(default = "thousand")]
    pub runs: u64,
    pub success: SuccessRule,
    #[serde(default)]
    pub parameters: Vec<Parameter>,
}

fn thousand() -> u64 {
    1000
}

/// A spec with its base scenario resolved: everything a run needs.
#[derive(Debug, Clone)]
pub struct Campaign {
    pub spec: Spec,
    pub base: Scenario,
    pub kinds: Vec<ControllerKind>,
}

/// One run's draw: its scenario seed and its parameter values, in spec order.
#[derive(Debug, Clone, PartialEq)]
pub struct Draw {
    pub index: u64,
    pub seed: u64,
    pub values: Vec<toml::Value>,
}

impl Spec {
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self> {
        let s: Spec = toml::from_str(text).with_context(|| format!("campaign spec {origin}"))?;
        s.validate()
            .with_context(|| format!("campaign spec {origin}"))?;
        Ok(s)
    }

    /// Range checks naming the field (the parameters' keys are checked on the scenario).
    pub fn validate(&self) -> Result<()> {
        let allowed = ControllerKind::ALL.map(|k| k.name()).join(", ");
        if self.controllers.is_empty() {
            bail!("controllers = []: at least one controller (allowed: {allowed})");
        }
        for c in &self.controllers {
            if ControllerKind::parse(c).is_none() {
                bail!("controllers: `{c}` is not a controller (allowed: {allowed})");
            }
        }
        if self.runs == 0 {
            bail!("runs = 0: out of range (allowed: >= 1)");
        }
        let m = self.success.max_error_m;
        if !(m.is_finite() && m > 0.0) {
            bail!("success.max_error_m = {m}: out of range (allowed: > 0)");
        }
        let mut seen = std::collections::BTreeSet::new();
        for c in &self.controllers {
            if !seen.insert(c) {
                bail!("controllers: `{c}` is listed twice");
            }
        }
        let mut keys = std::collections::BTreeSet::new();
        for (i, p) in self.parameters.iter().enumerate() {
            let f = |k: &str| format!("parameters[{i}].{k}");
            if !keys.insert(&p.key) {
                bail!("{} = {}: drawn twice", f("key"), p.key);
            }
            let finite = |name: &str, v: f64| {
                if v.is_finite() {
                    Ok(())
                } else {
                    Err(anyhow::anyhow!("{} = {v}: must be finite", f(name)))
                }
            };
            match &p.dist {
                Distribution::Uniform { low, high } => {
                    finite("low", *low)?;
                    finite("high", *high)?;
                    if high <= low {
                        bail!("{} = {high}: must exceed low = {low}", f("high"));
                    }
                }
                Distribution::Normal { mean, std } => {
                    finite("mean", *mean)?;
                    finite("std", *std)?;
                    if *std < 0.0 {
                        bail!("{} = {std}: out of range (allowed: std >= 0)", f("std"));
                    }
                }
                Distribution::LogUniform { low, high } => {
                    finite("low", *low)?;
                    finite("high", *high)?;
                    if !(*low > 0.0 && high > low) {
                        bail!(
                            "{} = {low}, high = {high}: out of range (allowed: 0 < low < high)",
                            f("low")
                        );
                    }
                }
                Distribution::Choice { values } if values.is_empty() => {
                    bail!("{} = []: at least one value", f("values"))
                }
                Distribution::Grid { low, high, steps } => {
                    finite("low", *low)?;
                    finite("high", *high)?;
                    if *steps == 0 {
                        bail!("{} = 0: out of range (allowed: >= 1)", f("steps"));
                    }
                }
                _ => {}
            }
        }
        Ok(())
    }
}

impl Campaign {
    /// Reads the spec at `path` and its base scenario.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read campaign spec {}", path.display()))?;
        let spec = Spec::from_toml_str(&text, &path.display().to_string())?;
        let base = if spec.base == "paper" {
            Scenario::paper()
        } else {
            let dir = path.parent().unwrap_or(Path::new("."));
            Scenario::load(&dir.join(&spec.base))?
        };
        Self::new(spec, base)
    }

    pub fn new(spec: Spec, base: Scenario) -> Result<Self> {
        spec.validate()?;
        let kinds = spec
            .controllers
            .iter()
            .filter_map(|c| ControllerKind::parse(c))
            .collect();
        let c = Self { spec, base, kinds };
        c.check_support().context("campaign spec")?;
        Ok(c)
    }

    /// Every key must land and the edges of every distribution must give a valid scenario:
    /// run 0's draw, and each parameter in turn at its bounds (each choice value, both ends of
    /// a uniform, log-uniform or grid, the mean of a normal).
    fn check_support(&self) -> Result<()> {
        let d0 = self.draw(0);
        for i in 0..self.spec.parameters.len() {
            if let Err(e) = self.check_edges(Some(&d0), i) {
                // The other parameters sit at run 0's draw, so one of theirs may be what is
                // wrong: the one whose key the refusal names, or one that fails alone on the
                // base (not merely for want of a field another one sets), is blamed first.
                if let Some(j) = self.parameter_named_by(&e).filter(|j| *j != i) {
                    self.check_edges(Some(&d0), j)?;
                }
                for j in (0..self.spec.parameters.len()).filter(|j| *j != i) {
                    if let Err(alone) = self.check_edges(None, j) {
                        if !format!("{alone:#}").contains("missing field") {
                            return Err(alone);
                        }
                    }
                }
                return Err(e);
            }
        }
        self.scenario(&d0)?;
        Ok(())
    }

    /// Every edge of parameter `i` (its value, bounds, mean or choices) with the others at
    /// `others` (None: parameter `i` alone on the base); a refusal names the edge's field.
    fn check_edges(&self, others: Option<&Draw>, i: usize) -> Result<()> {
        let p = &self.spec.parameters[i];
        let edges: Vec<(String, toml::Value)> = match &p.dist {
            Distribution::Fixed { value } => vec![("value".to_string(), value.clone())],
            Distribution::Choice { values } => values
                .iter()
                .enumerate()
                .map(|(j, v)| (format!("values[{j}]"), v.clone()))
                .collect(),
            Distribution::Uniform { low, high }
            | Distribution::LogUniform { low, high }
            | Distribution::Grid { low, high, .. } => vec![
                ("low".to_string(), toml::Value::Float(*low)),
                ("high".to_string(), toml::Value::Float(*high)),
            ],
            Distribution::Normal { mean, .. } => {
                vec![("mean".to_string(), toml::Value::Float(*mean))]
            }
        };
        // With the others at their draw, or parameter `i` alone on the base (a campaign of that
        // one parameter); either way the edge goes into slot `at` of the draw `d`.
        let owned;
        let (campaign, mut d, at) = match others {
            Some(d0) => (self, d0.clone(), i),
            None => {
                owned = Self {
                    spec: Spec {
                        parameters: vec![p.clone()],
                        ..self.spec.clone()
                    },
                    base: self.base.clone(),
                    kinds: self.kinds.clone(),
                };
                let d = Draw {
                    index: 0,
                    seed: 0,
                    values: vec![toml::Value::Boolean(false)],
                };
                (&owned, d, 0)
            }
        };
        for (field, v) in edges {
            d.values[at] = v.clone();
            campaign
                .scenario(&d)
                .with_context(|| format!("parameters[{i}].{field} = {v} ({})", p.key))?;
        }
        Ok(())
    }

    /// The parameter whose key is the scenario field `e` refuses, if any.
    fn parameter_named_by(&self, e: &anyhow::Error) -> Option<usize> {
        let field = e.chain().find_map(|c| match c.downcast_ref() {
            Some(scenario::ScenarioError::Invalid { problem, .. }) => Some(problem.field.clone()),
            _ => None,
        })?;
        self.spec.parameters.iter().position(|p| p.key == field)
    }

    /// The draw of run `index`.
    pub fn draw(&self, index: u64) -> Draw {
        let mut rng = ChaCha8Rng::seed_from_u64(self.spec.seed);
        rng.set_stream(index);
        let seed = rand::RngExt::random::<u64>(&mut rng);
        let values = self
            .spec
            .parameters
            .iter()
            .map(|p| draw_one(&p.dist, index, &mut rng))
            .collect();
        Draw {
            index,
            seed,
            values,
        }
    }

    /// The scenario of a draw: the base with the run's seed and every parameter set, validated.
    pub fn scenario(&self, d: &Draw) -> Result<Scenario> {
        let base = toml::Value::try_from(&self.base).context("serializing the base scenario")?;
        let mut doc = base.clone();
        set(
            &mut doc,
            "seed",
            toml::Value::Integer(d.seed as i64 & i64::MAX),
        )?;
        for (p, v) in self.spec.parameters.iter().zip(&d.values) {
            let v = match &p.relative_to {
                Some(r) => {
                    // Relative to the base scenario, whatever the parameters before this one set.
                    let base = get(&base, r).and_then(as_f64).with_context(|| {
                        format!("relative_to = {r}: not a number in the base scenario")
                    })?;
                    let x = as_f64(v)
                        .with_context(|| format!("{}: a relative draw must be a number", p.key))?;
                    toml::Value::Float(base * x)
                }
                None => v.clone(),
            };
            set(&mut doc, &p.key, v)?;
        }
        let text = toml::to_string(&doc).context("serializing the run's scenario")?;
        Ok(Scenario::from_toml_str(&text, &format!("run {}", d.index))?)
    }
}

fn draw_one(d: &Distribution, index: u64, rng: &mut ChaCha8Rng) -> toml::Value {
    let u = |rng: &mut ChaCha8Rng| rand::RngExt::random::<f64>(rng);
    match d {
        Distribution::Fixed { value } => value.clone(),
        Distribution::Uniform { low, high } => toml::Value::Float(low + (high - low) * u(rng)),
        Distribution::Normal { mean, std } => {
            let z: f64 = StandardNormal.sample(rng);
            toml::Value::Float(mean + std * z)
        }
        Distribution::LogUniform { low, high } => {
            toml::Value::Float((low.ln() + (high.ln() - low.ln()) * u(rng)).exp())
        }
        Distribution::Choice { values } => {
            let i = ((u(rng) * values.len() as f64) as usize).min(values.len() - 1);
            values[i].clone()
        }
        Distribution::Grid { low, high, steps } => {
            let k = index % *steps as u64;
            let x = if *steps > 1 {
                low + (high - low) * k as f64 / (*steps - 1) as f64
            } else {
                *low
            };
            toml::Value::Float(x)
        }
    }
}

fn as_f64(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(x) => Some(*x),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

fn get<'a>(doc: &'a toml::Value, key: &str) -> Option<&'a toml::Value> {
    key.split('.').try_fold(doc, |v, k| v.get(k))
}

/// Sets a dotted key, creating the tables on the way (an absent `[motors]` is created by its
/// first key; the scenario's own checks then refuse what is incomplete or unknown).
fn set(doc: &mut toml::Value, key: &str, v: toml::Value) -> Result<()> {
    let mut parts: Vec<&str> = key.split('.').collect();
    let Some(last) = parts.pop() else {
        bail!("parameter key `{key}`: empty");
    };
    let mut cur = doc;
    for p in parts {
        let table = cur.as_table_mut().with_context(|| {
            format!("parameter key `{key}`: `{p}` is inside a value, not a table")
        })?;
        cur = table
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::map::Map::new()));
    }
    match cur.as_table_mut() {
        Some(t) => {
            t.insert(last.to_string(), v);
            Ok(())
        }
        None => bail!("parameter key `{key}`: its parent is not a table"),
    }
}
