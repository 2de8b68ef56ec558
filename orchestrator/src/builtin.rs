//! The launch files compiled into pixelstage (deploy/*.toml, with the toolpaths
//! they name): `pixelstage launch list` and `launch show NAME [--write DIR]`, and
//! `--launch NAME` wherever a command takes a launch file.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _, Result};
use pixelstage_interfaces::launch::Launch;

/// One built-in launch file.
#[derive(Debug, Clone, Copy)]
pub struct Builtin {
    /// Its name (the file's stem).
    pub name: &'static str,
    /// Its text.
    pub text: &'static str,
    /// The files it names, relative to it, with their texts.
    pub files: &'static [(&'static str, &'static str)],
}

macro_rules! builtin {
    ($name:literal $(, $file:literal)*) => {
        Builtin {
            name: $name,
            text: include_str!(concat!("../../deploy/", $name, ".toml")),
            files: &[$(($file, include_str!(concat!("../../deploy/", $file)))),*],
        }
    };
}

/// Every built-in launch file, the default first.
pub const BUILTINS: &[Builtin] = &[
    builtin!("sim"),
    builtin!("realtime-supervised"),
    builtin!("square-model-planner"),
    builtin!("compare-feedback"),
    builtin!("gcode-part", "parts/bracket.nc"),
    builtin!("msp-mismatch"),
    builtin!("paper-fig15-tau100", "paths/fig15.csv"),
    builtin!("paper-fig15-tau300", "paths/fig15.csv"),
    builtin!("step-pi-100ms"),
    builtin!("step-smith-100ms"),
    builtin!("identify"),
    builtin!("three-hosts"),
    builtin!("sim-binaries"),
];

impl Builtin {
    /// The built-in named `name` (with or without `.toml`).
    pub fn find(name: &str) -> Option<&'static Builtin> {
        let stem = name.strip_suffix(".toml").unwrap_or(name);
        BUILTINS.iter().find(|b| b.name == stem)
    }

    /// What its first comment says it is.
    pub fn description(&self) -> String {
        let mut words = Vec::new();
        for line in self.text.lines() {
            let Some(l) = line.strip_prefix('#') else {
                break;
            };
            let l = l.trim();
            if l.is_empty() || l.starts_with("pixelstage run") || l.starts_with('`') {
                break;
            }
            words.push(l.to_string());
            if l.ends_with('.') || l.ends_with(':') {
                break;
            }
        }
        let text = words.join(" ");
        let text = text.strip_prefix("pixelstage ").unwrap_or(&text);
        let text = text
            .strip_prefix(&format!("{}: ", self.name))
            .unwrap_or(text);
        // Its first sentence ("Fig. 15" is no end of one).
        let b = text.as_bytes();
        let end = (0..b.len())
            .find(|&i| {
                b[i] == b'.'
                    && (i + 1 == b.len()
                        || (b[i + 1] == b' '
                            && b.get(i + 2)
                                .is_some_and(|c| c.is_ascii_uppercase() || *c == b'`')))
            })
            .unwrap_or(b.len());
        text[..end].trim_end_matches(':').to_string()
    }

    /// Its name as errors and summaries show it.
    pub fn label(&self) -> String {
        format!("deploy/{}.toml (built in)", self.name)
    }

    /// Parse it (it may extend sim.toml). Built-ins that name files of their own
    /// cannot run from the text alone: they say how to write them out.
    pub fn launch(&self) -> Result<Launch> {
        if let Some((f, _)) = self.files.first() {
            bail!(
                "the built-in launch file {} names {f}, relative to it: write both out with \
                 `pixelstage launch show {} --write DIR` and run DIR/{}.toml",
                self.name,
                self.name,
                self.name
            );
        }
        Ok(Launch::parse_builtin(self.text, &self.label())?)
    }

    /// Write it and the files it names into `dir`; returns the launch file's path.
    pub fn write(&self, dir: &Path) -> Result<PathBuf> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let mut texts = vec![(format!("{}.toml", self.name), self.text)];
        texts.extend(self.files.iter().map(|(f, t)| (f.to_string(), *t)));
        if self.text.contains("extends = \"sim.toml\"") && self.name != "sim" {
            texts.push(("sim.toml".to_string(), Launch::DEFAULT_TEXT));
        }
        for (name, _) in &texts {
            let p = dir.join(name);
            if p.exists() {
                bail!("{} exists already: nothing written", p.display());
            }
        }
        for (name, text) in texts {
            let p = dir.join(&name);
            if let Some(parent) = p.parent() {
                std::fs::create_dir_all(parent)
                    .with_context(|| format!("cannot create {}", parent.display()))?;
            }
            std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))?;
        }
        Ok(dir.join(format!("{}.toml", self.name)))
    }
}

/// The launch file `path` names: a file, or else (a bare name that is no file) a
/// built-in one.
pub fn resolve(path: &Path) -> Result<Option<&'static Builtin>> {
    if path.exists() {
        return Ok(None);
    }
    let s = path.to_string_lossy();
    if s.contains('/') {
        return Ok(None);
    }
    Ok(Builtin::find(&s))
}

/// `pixelstage launch list`: each built-in's name and what it is.
pub fn list() -> String {
    let width = BUILTINS.iter().map(|b| b.name.len()).max().unwrap_or(0);
    let mut out = String::new();
    for b in BUILTINS {
        let files = if b.files.is_empty() {
            String::new()
        } else {
            format!(
                " [with {}]",
                b.files.iter().map(|f| f.0).collect::<Vec<_>>().join(", ")
            )
        };
        out.push_str(&format!("{:width$}  {}{files}\n", b.name, b.description()));
    }
    out.push_str(
        "\n`pixelstage launch show NAME` prints one; `--write DIR` writes it (and the files it \
         names) to DIR; `--launch NAME` runs one.\n",
    );
    out
}

/// `pixelstage launch show NAME [--write DIR]`.
pub fn show(name: &str, write: Option<&Path>) -> Result<String> {
    let Some(b) = Builtin::find(name) else {
        bail!(
            "no built-in launch file {name:?}: the built-in ones are {}",
            BUILTINS
                .iter()
                .map(|b| b.name)
                .collect::<Vec<_>>()
                .join(", ")
        );
    };
    Ok(match write {
        Some(dir) => format!("wrote {}\n", b.write(dir)?.display()),
        None => b.text.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_parses_and_says_what_it_is() {
        for b in BUILTINS {
            assert!(!b.description().is_empty(), "{}", b.name);
            assert!(!b.description().starts_with("pixelstage"), "{}", b.name);
            if b.files.is_empty() {
                b.launch().unwrap_or_else(|e| panic!("{}: {e:#}", b.name));
            } else {
                let e = b.launch().unwrap_err().to_string();
                assert!(e.contains("--write DIR"), "{e}");
            }
        }
        assert_eq!(
            Builtin::find("sim.toml").unwrap().text,
            Launch::DEFAULT_TEXT
        );
        assert!(Builtin::find("nope").is_none());
    }

    #[test]
    fn a_builtin_with_files_is_written_out_whole_and_then_loads() {
        let dir = std::env::temp_dir().join(format!("pxs-builtin-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let b = Builtin::find("paper-fig15-tau100").unwrap();
        let file = b.write(&dir).unwrap();
        assert!(dir.join("paths/fig15.csv").is_file());
        Launch::load(&file).unwrap();
        // A second write would overwrite: refused, and the first is untouched.
        let e = b.write(&dir).unwrap_err().to_string();
        assert!(e.contains("exists already"), "{e}");
        assert_eq!(std::fs::read_to_string(&file).unwrap(), b.text);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
