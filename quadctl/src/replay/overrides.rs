//! `--set path=value`: one field of the controller's configuration changed for a replay
//! (`controller.eso_bandwidth_scale=0.5`). The path must name an existing field; the value is
//! read as JSON (a number, `true`, a list) or else taken as a string; the changed configuration
//! passes the task's own validation, so a bad value is refused with the field and its range.

use anyhow::{bail, Context, Result};
use rt_controller::task::ControllerTaskConfig;
use serde_json::Value;

/// Applies every `path=value` to `cfg`.
pub fn apply(cfg: &ControllerTaskConfig, sets: &[String]) -> Result<ControllerTaskConfig> {
    let mut v = serde_json::to_value(cfg).context("the configuration as JSON")?;
    for set in sets {
        let Some((path, value)) = set.split_once('=') else {
            bail!("--set {set:?}: expected path=value (e.g. controller.eso_bandwidth_scale=0.5)");
        };
        let value: Value =
            serde_json::from_str(value).unwrap_or_else(|_| Value::String(value.to_string()));
        let mut at = &mut v;
        let mut walked = Vec::new();
        for key in path.split('.') {
            let fields: Vec<String> = match &*at {
                Value::Object(o) => o.keys().cloned().collect(),
                _ => Vec::new(),
            };
            walked.push(key);
            match at {
                Value::Object(o) if o.contains_key(key) => {
                    at = o.get_mut(key).context("field")?;
                }
                _ => bail!(
                    "--set {path}: no field {:?} (fields here: {})",
                    walked.join("."),
                    if fields.is_empty() {
                        "none, not a table".to_string()
                    } else {
                        fields.join(", ")
                    }
                ),
            }
        }
        *at = value;
    }
    let out: ControllerTaskConfig =
        serde_json::from_value(v).context("--set: the changed configuration")?;
    // The task's own checks (the controller design's ranges among them).
    rt_controller::task::ControllerTask::new(out.clone(), 1, 1, false)
        .context("--set: the changed configuration")?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> ControllerTaskConfig {
        crate::realtime::setup::controller_task_config(
            &scenario::Scenario::paper(),
            control_core::controller::ControllerKind::Adrc,
        )
    }

    #[test]
    fn a_field_is_changed_and_a_bad_path_or_value_is_refused_with_its_name() {
        let cfg = paper();
        let out = apply(&cfg, &["controller.eso_bandwidth_scale=0.5".into()]).expect("set");
        assert_eq!(out.controller.eso_bandwidth_scale, 0.5);
        assert_eq!(out.vehicle, cfg.vehicle);

        let e = apply(&cfg, &["controller.eso_bandwith_scale=0.5".into()]).expect_err("typo");
        let e = format!("{e:#}");
        assert!(e.contains("controller.eso_bandwith_scale") && e.contains("eso_bandwidth_scale"));

        let e = apply(&cfg, &["controller.eso_bandwidth_scale=-1".into()]).expect_err("range");
        assert!(format!("{e:#}").contains("eso_bandwidth_scale"), "{e:#}");
        assert!(apply(&cfg, &["no-equals".into()]).is_err());
    }
}
