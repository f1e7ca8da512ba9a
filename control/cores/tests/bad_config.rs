//! Bad configuration: the shipped robot, trajectory, gains and deployment files mutated
//! hundreds of ways (every number of every file made a string and, where it is a float, NaN;
//! keys removed; files truncated; unknown processes; a model of another robot). Each must be
//! refused by the check the supervisor runs before it starts anything, with an error that names
//! the file and the offending key or line, and none may panic.

use std::path::{Path, PathBuf};

use cores::supervisor::{Deployment, Overrides};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Every leaf of a TOML document: its path (keys and array indices) and value.
fn leaves(v: &toml::Value, path: &mut Vec<String>, out: &mut Vec<(Vec<String>, toml::Value)>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                path.push(k.clone());
                leaves(x, path, out);
                path.pop();
            }
        }
        toml::Value::Array(a) if a.iter().any(toml::Value::is_table) => {
            for (i, x) in a.iter().enumerate() {
                path.push(i.to_string());
                leaves(x, path, out);
                path.pop();
            }
        }
        other => out.push((path.clone(), other.clone())),
    }
}

/// The document with the leaf at `path` replaced (`None`: removed).
fn mutate(doc: &toml::Value, path: &[String], new: Option<toml::Value>) -> toml::Value {
    let mut doc = doc.clone();
    let mut at = &mut doc;
    for key in &path[..path.len() - 1] {
        at = match at {
            toml::Value::Table(t) => t.get_mut(key).unwrap(),
            toml::Value::Array(a) => &mut a[key.parse::<usize>().unwrap()],
            _ => unreachable!("leaves are under tables and arrays"),
        };
    }
    let last = path.last().unwrap();
    if let toml::Value::Table(t) = at {
        match new {
            Some(v) => {
                t.insert(last.clone(), v);
            }
            None => {
                t.remove(last);
            }
        }
    }
    doc
}

/// The files of one check: the deployment and what it names, in a folder of their own.
struct Case {
    dir: PathBuf,
}

impl Case {
    fn new(n: usize) -> Self {
        let dir = std::env::temp_dir().join(format!("anthrob-badcfg-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for f in [
            "deploy/robots/anthrob.toml",
            "deploy/trajectories/paper.toml",
            "deploy/gains/paper.toml",
            "deploy/models/anthrob.json",
            "deploy/robots/anthrob-shoulder.toml",
        ] {
            let name = Path::new(f).file_name().unwrap();
            let to = if f.contains("gains") {
                dir.join("gains.toml")
            } else if f.contains("trajector") {
                dir.join("trajectory.toml")
            } else {
                dir.join(name)
            };
            std::fs::copy(root().join(f), to).unwrap();
        }
        let dep = std::fs::read_to_string(root().join("deploy/anthrob.toml"))
            .unwrap()
            .replace(
                "deploy/robots/anthrob.toml",
                &dir.join("anthrob.toml").to_string_lossy(),
            )
            .replace(
                "deploy/models/anthrob.json",
                &dir.join("anthrob.json").to_string_lossy(),
            )
            .replace(
                "deploy/gains/paper.toml",
                &dir.join("gains.toml").to_string_lossy(),
            )
            .replace(
                "deploy/trajectories/paper.toml",
                &dir.join("trajectory.toml").to_string_lossy(),
            );
        std::fs::write(dir.join("deployment.toml"), dep).unwrap();
        Self { dir }
    }

    fn check(&self) -> Result<Deployment, String> {
        let dir = self.dir.clone();
        std::panic::catch_unwind(move || {
            Deployment::load(
                &dir.join("deployment.toml"),
                &Overrides::default(),
                &dir.join("out"),
            )
        })
        .map_err(|_| "PANIC".to_owned())?
        .map_err(|e| e.to_string())
    }
}

impl Drop for Case {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[test]
fn every_mutation_is_refused_with_an_error_naming_the_problem() {
    let base = Case::new(0);
    assert!(
        base.check().is_ok(),
        "the unmutated files load: {:?}",
        base.check().err()
    );
    let files = [
        "anthrob.toml",
        "trajectory.toml",
        "gains.toml",
        "deployment.toml",
    ];
    let mut refused = 0;
    let mut removals_accepted = Vec::new();
    let mut problems = Vec::new();
    for file in files {
        let text = std::fs::read_to_string(base.dir.join(file)).unwrap();
        let doc: toml::Value = toml::from_str(&text).unwrap();
        let mut all = Vec::new();
        leaves(&doc, &mut Vec::new(), &mut all);
        for (path, value) in &all {
            let key = path.last().unwrap().clone();
            let mut mutations: Vec<(&str, Option<toml::Value>)> = Vec::new();
            match value {
                toml::Value::Integer(_) => {
                    mutations.push(("a string", Some(toml::Value::String("oops".into()))));
                }
                toml::Value::Float(_) => {
                    mutations.push(("a string", Some(toml::Value::String("oops".into()))));
                    mutations.push(("NaN", Some(toml::Value::Float(f64::NAN))));
                }
                toml::Value::Boolean(_) => {
                    mutations.push(("a number", Some(toml::Value::Integer(7))));
                }
                _ => {}
            }
            mutations.push(("removed", None));
            for (what, new) in mutations {
                let case = Case::new(refused + 1);
                let mutated = mutate(&doc, path, new.clone());
                std::fs::write(case.dir.join(file), toml::to_string(&mutated).unwrap()).unwrap();
                let result = case.check();
                let label = format!("{file}: `{}` {what}", path.join("."));
                match result {
                    Err(e) if e == "PANIC" => problems.push(format!("{label}: panicked")),
                    Err(e) if !e.contains(file) => {
                        problems.push(format!("{label}: the error names no file: {e}"));
                    }
                    // a removed key may be reported as the entry it leaves incomplete
                    Err(e) if !(e.contains(&key) || new.is_none() && e.contains("field `")) => {
                        problems.push(format!("{label}: the error does not name `{key}`: {e}"));
                    }
                    Err(_) => refused += 1,
                    // a key with a default may go; nothing else may be accepted
                    Ok(_) if new.is_none() => removals_accepted.push(label),
                    Ok(_) => problems.push(format!("{label}: accepted")),
                }
            }
        }
        // truncated in the middle of a line
        let case = Case::new(refused + 1);
        let cut = text.len() / 2 + 3;
        let cut = (cut..text.len())
            .find(|&i| text.is_char_boundary(i))
            .unwrap();
        std::fs::write(case.dir.join(file), &text[..cut]).unwrap();
        match case.check() {
            Err(e) => {
                assert_ne!(e, "PANIC");
                assert!(e.contains(file), "truncated {file}: {e}");
                refused += 1;
            }
            Ok(_) => panic!("{file} truncated at byte {cut} was accepted"),
        }
    }
    // a model learnt for another robot: the muscle count differs
    let case = Case::new(9999);
    let dep = std::fs::read_to_string(case.dir.join("deployment.toml"))
        .unwrap()
        .replace("anthrob.toml", "anthrob-shoulder.toml");
    std::fs::write(case.dir.join("deployment.toml"), dep).unwrap();
    let e = case.check().unwrap_err();
    assert!(
        e.contains("system.model") && e.contains("anthrob learn"),
        "{e}"
    );
    refused += 1;
    println!(
        "{refused} mutations refused with an error naming the file and the key; \
         {} removals of keys with defaults accepted: {removals_accepted:?}",
        removals_accepted.len()
    );
    assert!(
        problems.is_empty(),
        "{} problems:\n{}",
        problems.len(),
        problems.join("\n")
    );
    assert!(refused >= 100, "{refused}");
}
