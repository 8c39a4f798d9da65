//! Bias presets and overrides from a text file.
//!
//! Format (one setting per line, `#` starts a comment):
//!
//! ```text
//! # applies to every camera
//! bias_diff_on = 20        # IMX636: offset from the factory code
//! [00ca0009]               # only the camera with this serial
//! bias_fo = -10
//! [DVX00123]
//! preset = high            # DVXplorer presets: very_low, low, default, high, very_high
//! ONBN = 0x5FFF            # DAVIS: the encoded 16-bit bias word by libcaer name
//! ```
//!
//! OpenEB's own `.bias` lines (`<value> % <name>`) are accepted too.

use crate::error::DriverError;

/// Bias settings for one camera (or for all, before [`BiasConfig::for_serial`]).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct BiasConfig {
    entries: Vec<(String, i64)>,
    preset: Option<String>,
    sections: Vec<(String, BiasConfig)>,
}

fn parse_value(s: &str) -> Option<i64> {
    let s = s.trim();
    let (neg, body) = match s.strip_prefix('-') {
        Some(b) => (true, b),
        None => (false, s.strip_prefix('+').unwrap_or(s)),
    };
    let v = match body.strip_prefix("0x").or_else(|| body.strip_prefix("0X")) {
        Some(h) => i64::from_str_radix(h, 16).ok()?,
        None => body.parse().ok()?,
    };
    Some(if neg { -v } else { v })
}

impl BiasConfig {
    /// Parses the text of a bias file; `what` names it in errors.
    pub fn parse(text: &str, what: &str) -> Result<BiasConfig, DriverError> {
        let mut top = BiasConfig::default();
        let mut current: Option<(String, BiasConfig)> = None;
        for (i, raw) in text.lines().enumerate() {
            let line_no = i + 1;
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            if let Some(name) = line.strip_prefix('[') {
                let Some(name) = name.strip_suffix(']') else {
                    return Err(DriverError::Config(format!(
                        "{what}:{line_no}: section header {line:?} lacks its closing ]"
                    )));
                };
                if let Some(done) = current.take() {
                    top.sections.push(done);
                }
                current = Some((name.trim().to_string(), BiasConfig::default()));
                continue;
            }
            let (name, value) = if let Some((v, n)) = line.split_once('%') {
                (n.trim(), v.trim())
            } else if let Some((n, v)) = line.split_once('=') {
                (n.trim(), v.trim())
            } else {
                return Err(DriverError::Config(format!(
                    "{what}:{line_no}: expected `name = value`, got {line:?}"
                )));
            };
            if name.is_empty() || name.contains(char::is_whitespace) {
                return Err(DriverError::Config(format!(
                    "{what}:{line_no}: bad bias name {name:?}"
                )));
            }
            let target = match &mut current {
                Some((_, c)) => c,
                None => &mut top,
            };
            if name == "preset" {
                target.preset = Some(value.to_string());
                continue;
            }
            let Some(v) = parse_value(value) else {
                return Err(DriverError::Config(format!(
                    "{what}:{line_no}: value {value:?} of {name} is not a whole number"
                )));
            };
            target.entries.retain(|(n, _)| n != name);
            target.entries.push((name.to_string(), v));
        }
        if let Some(done) = current.take() {
            top.sections.push(done);
        }
        Ok(top)
    }

    /// Reads and parses a bias file.
    pub fn load(path: &std::path::Path) -> Result<BiasConfig, DriverError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| DriverError::Config(format!("{}: {e}", path.display())))?;
        BiasConfig::parse(&text, &path.display().to_string())
    }

    /// The settings for the camera with `serial`: the common ones, overridden by its section.
    pub fn for_serial(&self, serial: &str) -> BiasConfig {
        let mut out = BiasConfig {
            entries: self.entries.clone(),
            preset: self.preset.clone(),
            sections: Vec::new(),
        };
        for (name, sec) in &self.sections {
            if name.eq_ignore_ascii_case(serial) {
                for (n, v) in &sec.entries {
                    out.entries.retain(|(m, _)| m != n);
                    out.entries.push((n.clone(), *v));
                }
                if sec.preset.is_some() {
                    out.preset = sec.preset.clone();
                }
            }
        }
        out
    }

    /// Named values in file order (later lines replace earlier ones).
    pub fn entries(&self) -> impl Iterator<Item = (&str, i64)> {
        self.entries.iter().map(|(n, v)| (n.as_str(), *v))
    }

    /// The preset name, if one was given.
    pub fn preset(&self) -> Option<&str> {
        self.preset.as_deref()
    }

    /// Whether nothing is set (the camera keeps its defaults).
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty() && self.preset.is_none()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sections_override_common_settings() {
        let c = BiasConfig::parse(
            "bias_fo = 5\nbias_hpf = 0x10 # c\n[00CA0009]\nbias_fo = -7\n[x]\npreset = high\n",
            "t",
        )
        .unwrap();
        let a = c.for_serial("00ca0009");
        assert_eq!(
            a.entries().collect::<Vec<_>>(),
            [("bias_hpf", 16), ("bias_fo", -7)]
        );
        assert_eq!(c.for_serial("x").preset(), Some("high"));
        assert_eq!(c.for_serial("other").entries().count(), 2);
    }

    #[test]
    fn openeb_bias_lines_parse() {
        let c = BiasConfig::parse("0 % bias_diff\n-20 % bias_diff_off\n", "f").unwrap();
        assert_eq!(c.entries().nth(1), Some(("bias_diff_off", -20)));
    }

    #[test]
    fn bad_lines_name_file_and_line() {
        let e = BiasConfig::parse("bias_fo = 5\nbias_fo five\n", "b.txt").unwrap_err();
        assert!(e.to_string().contains("b.txt:2"), "{e}");
        assert!(BiasConfig::parse("x = y\n", "b").is_err());
        assert!(BiasConfig::parse("[open\n", "b").is_err());
    }
}
