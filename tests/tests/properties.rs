//! Property tests (issue 17, item 5). The scenario and campaign-spec parsers, given any value in
//! any field or a file cut anywhere, never panic, and what they refuse they refuse naming the
//! field; the message validator never panics on arbitrary bytes, and every receiver's verdict is
//! the validator's.

use msgs::{
    BaroSample, ControllerTelemetry, GpsSample, HealthStats, ImuSample, Inbox, Message,
    MotorCommand, RunControl, StateMeasurement, TruthState,
};
use proptest::prelude::*;
use quadctl::campaign::spec::{Campaign, Spec};
use scenario::{Scenario, PAPER_TOML};

const DEFAULT_CAMPAIGN: &str = include_str!("../../campaigns/default.toml");

/// Every `key = value` line of `text`: (line index, key).
fn key_lines(text: &str) -> Vec<(usize, String)> {
    text.lines()
        .enumerate()
        .filter_map(|(i, l)| {
            let l = l.trim_start();
            if l.starts_with('#') || l.starts_with('[') {
                return None;
            }
            let (k, _) = l.split_once('=')?;
            let k = k.trim();
            (!k.is_empty() && k.bytes().all(|c| c.is_ascii_alphanumeric() || c == b'_'))
                .then(|| (i, k.to_string()))
        })
        .collect()
}

/// `text` with the value of line `line` (a `key = value` line) replaced by `value`.
fn with_value(text: &str, line: usize, value: &str) -> String {
    text.lines()
        .enumerate()
        .map(|(i, l)| {
            if i == line {
                let key = l.split_once('=').map_or(l, |(k, _)| k);
                format!("{key}= {value}")
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// TOML values of every type, the absurd and the broken among them.
fn toml_value() -> impl Strategy<Value = String> {
    let float = any::<f64>().prop_map(|v| {
        if v.is_nan() {
            "nan".to_string()
        } else if v.is_infinite() {
            if v > 0.0 { "inf" } else { "-inf" }.to_string()
        } else {
            format!("{v:?}")
        }
    });
    prop_oneof![
        float,
        any::<i64>().prop_map(|v| v.to_string()),
        (-1e3f64..1e3).prop_map(|v| format!("{v}")),
        "[a-z_]{0,10}".prop_map(|s| format!("\"{s}\"")),
        any::<bool>().prop_map(|b| b.to_string()),
        prop::collection::vec(-1e4f64..1e4, 0..7).prop_map(|v| format!(
            "[{}]",
            v.iter()
                .map(|x| format!("{x:?}"))
                .collect::<Vec<_>>()
                .join(", ")
        )),
        prop::sample::select(vec![
            "{}",
            "[[1, 2], 3]",
            "1e400",
            "-0.0",
            "0",
            "\"\"",
            "[",
            "= 3",
            "0x10",
            "1979-05-27T07:32:00Z",
            "{ a = 1 }",
        ])
        .prop_map(str::to_string),
    ]
}

/// A refusal names the field: its key (the last component of a dotted name), or, for a text
/// that is no longer TOML, points at the line (0-based `line`) or after it — never at an earlier
/// field: an unclosed bracket or quote runs on until the parser cannot go on.
fn names_the_field(message: &str, key: &str, line: usize) -> bool {
    if message.contains(key) {
        return true;
    }
    let Some(rest) = message.split("TOML parse error at line ").nth(1) else {
        return false;
    };
    let n: usize = rest
        .chars()
        .take_while(char::is_ascii_digit)
        .collect::<String>()
        .parse()
        .unwrap_or(0);
    n > line
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn any_value_in_any_scenario_field_is_parsed_or_refused_by_name(
        pick in any::<prop::sample::Index>(),
        value in toml_value(),
    ) {
        let lines = key_lines(PAPER_TOML);
        let (line, key) = &lines[pick.index(lines.len())];
        let text = with_value(PAPER_TOML, *line, &value);
        if let Err(e) = Scenario::from_toml_str(&text, "prop") {
            let m = e.to_string();
            prop_assert!(names_the_field(&m, key, *line), "{key} = {value}: {m}");
        }
    }

    #[test]
    fn a_scenario_cut_anywhere_is_parsed_or_refused_with_a_reason(cut in 0usize..PAPER_TOML.len()) {
        let mut at = cut;
        while !PAPER_TOML.is_char_boundary(at) {
            at -= 1;
        }
        if let Err(e) = Scenario::from_toml_str(&PAPER_TOML[..at], "prop") {
            let m = e.to_string();
            prop_assert!(
                m.contains("missing field") || m.contains("line") || m.contains(" = "),
                "cut at {at}: {m}"
            );
        }
    }

    #[test]
    fn any_value_in_any_campaign_field_is_parsed_or_refused_by_name(
        pick in any::<prop::sample::Index>(),
        value in toml_value(),
    ) {
        let lines = key_lines(DEFAULT_CAMPAIGN);
        let (line, key) = &lines[pick.index(lines.len())];
        let text = with_value(DEFAULT_CAMPAIGN, *line, &value);
        let verdict = Spec::from_toml_str(&text, "prop")
            .and_then(|spec| Campaign::new(spec, Scenario::paper()));
        if let Err(e) = verdict {
            let m = format!("{e:#}");
            // A key's value is itself a field name: refusing it names it.
            let named = names_the_field(&m, key, *line)
                || (key == "key" && m.contains(value.trim_matches('"')));
            prop_assert!(named, "{key} = {value}: {m}");
        }
    }

    #[test]
    fn a_campaign_spec_cut_anywhere_is_parsed_or_refused_with_a_reason(
        cut in 0usize..DEFAULT_CAMPAIGN.len()
    ) {
        let mut at = cut;
        while !DEFAULT_CAMPAIGN.is_char_boundary(at) {
            at -= 1;
        }
        let verdict = Spec::from_toml_str(&DEFAULT_CAMPAIGN[..at], "prop")
            .and_then(|spec| Campaign::new(spec, Scenario::paper()));
        if let Err(e) = verdict {
            let m = format!("{e:#}");
            prop_assert!(
                m.contains("missing field") || m.contains("line") || m.contains(" = ")
                    || m.contains("controllers") || m.contains("parameters["),
                "cut at {at}: {m}"
            );
        }
    }
}

/// A message of type `M` made of `bytes` (any bit pattern is a valid value of every field: the
/// layout rules of `msgs::messages` allow only f64, u64 and u8 fields, with explicit padding).
fn from_bytes<M: Message>(bytes: &[u8]) -> M {
    assert_eq!(bytes.len(), std::mem::size_of::<M>());
    // SAFETY: the length is the type's, `read_unaligned` needs no alignment, and every field of
    // every message type is an integer or a float, for which any bits are a value.
    unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<M>()) }
}

/// Arbitrary bytes as `M`: the validator does not panic, and both receivers (`accept`, and
/// `accept_fresh` at the message's own stamp) give its verdict, counting a refusal once.
fn receivers_agree_with_the_validator<M: Message>(bytes: &[u8], run_id: u64) {
    let m: M = from_bytes(bytes);
    let verdict = m.validate(run_id);
    let mut inbox = Inbox::<M>::new(run_id);
    assert_eq!(inbox.accept(&m).err(), verdict.err(), "{m:?}");
    assert_eq!(inbox.rejected, u64::from(verdict.is_err()));
    let mut fresh = Inbox::<M>::new(run_id);
    let now = m.header().stamp_ns;
    assert_eq!(
        fresh.accept_fresh(&m, now, u64::MAX).err(),
        verdict.err(),
        "{m:?}"
    );
    assert_eq!(fresh.latest().is_some(), verdict.is_ok());
}

fn bytes_of<M>() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(any::<u8>(), std::mem::size_of::<M>())
}

/// Bytes that are mostly a valid message of the run, with a few bytes set at random: most
/// cases then reach the payload checks instead of failing on the run id.
fn near_valid<M: Message + Default>(run_id: u64) -> impl Strategy<Value = Vec<u8>> {
    let mut base = M::default();
    base.header_mut().run_id = run_id;
    base.header_mut().stamp_ns = 1;
    // SAFETY: reading the bytes of a plain-old-data value of its own size.
    let bytes: Vec<u8> = unsafe {
        std::slice::from_raw_parts((&base as *const M).cast::<u8>(), std::mem::size_of::<M>())
    }
    .to_vec();
    let n = bytes.len();
    prop::collection::vec((0..n, any::<u8>()), 0..4).prop_map(move |edits| {
        let mut b = bytes.clone();
        for (i, v) in edits {
            b[i] = v;
        }
        b
    })
}

const RUN: u64 = 0x5eed;

macro_rules! message_properties {
    ($($name:ident: $t:ty),* $(,)?) => {
        proptest! {
            #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]
            $(
                #[test]
                fn $name(random in bytes_of::<$t>(), edited in near_valid::<$t>(RUN)) {
                    receivers_agree_with_the_validator::<$t>(&random, RUN);
                    receivers_agree_with_the_validator::<$t>(&edited, RUN);
                }
            )*
        }
    };
}

message_properties!(
    truth_state_bytes: TruthState,
    imu_sample_bytes: ImuSample,
    gps_sample_bytes: GpsSample,
    baro_sample_bytes: BaroSample,
    state_measurement_bytes: StateMeasurement,
    motor_command_bytes: MotorCommand,
    controller_telemetry_bytes: ControllerTelemetry,
    health_stats_bytes: HealthStats,
    run_control_bytes: RunControl,
);

/// The edited valid messages reach the payload checks: a NaN in a payload field is refused as
/// non-finite, whichever field it is.
#[test]
fn a_nan_anywhere_in_an_imu_payload_is_refused_as_non_finite() {
    let mut m = ImuSample::default();
    m.header.run_id = RUN;
    m.header.stamp_ns = 1;
    m.validate(RUN)
        .expect("the default sample of the run is valid");
    let header = std::mem::size_of::<msgs::Header>();
    let floats = (std::mem::size_of::<ImuSample>() - header) / 8;
    let mut refused = 0;
    for k in 0..floats {
        let mut bytes: Vec<u8> = unsafe {
            // SAFETY: as in `near_valid`.
            std::slice::from_raw_parts(
                (&m as *const ImuSample).cast::<u8>(),
                std::mem::size_of::<ImuSample>(),
            )
        }
        .to_vec();
        let at = header + 8 * k;
        bytes[at..at + 8].copy_from_slice(&f64::NAN.to_ne_bytes());
        let nan: ImuSample = from_bytes(&bytes);
        if matches!(
            nan.validate(RUN),
            Err(msgs::InvalidReason::NonFinite { .. })
        ) {
            refused += 1;
        }
    }
    // The IMU payload is floats only (gyro, accel, mag): every word of it.
    assert_eq!(refused, floats, "{refused} of {floats} words refused");
}
