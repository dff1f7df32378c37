//! Output paths that must not be (or lie inside) an input of the same command: a write that
//! replaces its own input loses the data.

use std::path::{Component, Path, PathBuf};

use anyhow::bail;

/// `path` absolute, with `.`/`..` and symbolic links resolved as far as it exists: the
/// canonical form of its deepest existing ancestor joined with the rest. Two names of one
/// file compare equal even when the file does not exist yet (`dir/new.csv` and
/// `./dir/../dir/new.csv`).
pub fn resolved(path: &Path) -> PathBuf {
    let absolute = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir().map_or_else(|_| path.to_path_buf(), |d| d.join(path))
    };
    // the longest existing prefix, canonicalised; the rest appended lexically
    let mut rest: Vec<Component<'_>> = Vec::new();
    let mut head = absolute.as_path();
    loop {
        if let Ok(c) = std::fs::canonicalize(head) {
            let mut out = c;
            for comp in rest.iter().rev() {
                match comp {
                    Component::ParentDir => {
                        out.pop();
                    }
                    Component::CurDir => {}
                    other => out.push(other.as_os_str()),
                }
            }
            return out;
        }
        match (head.parent(), head.components().next_back()) {
            (Some(parent), Some(last)) => {
                rest.push(last);
                head = parent;
            }
            _ => return absolute,
        }
    }
}

/// Refuses `out` (given as `out_flag`) when it is one of `inputs` (`(flag, path)`) or lies inside
/// one of them (an input directory), naming both: writing it would replace that input.
///
/// ```ignore
/// check_output("--out", Path::new("h.json"), &[("--config", Path::new("./h.json"))])
///     .unwrap_err(); // "--out h.json: is --config h.json, which the output would replace …"
/// ```
pub fn check_output(out_flag: &str, out: &Path, inputs: &[(&str, &Path)]) -> anyhow::Result<()> {
    let o = resolved(out);
    for (flag, input) in inputs {
        let i = resolved(input);
        if o == i {
            bail!(
                "{out_flag} {}: is {flag} {}, which the output would replace; choose another \
                 {out_flag}",
                out.display(),
                input.display()
            );
        }
        if o.starts_with(&i) && input.is_dir() {
            bail!(
                "{out_flag} {}: lies inside {flag} {}, which the output must not change; choose \
                 another {out_flag}",
                out.display(),
                input.display()
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_file_under_two_names_is_the_same_output_existing_or_not() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir(d.join("sub")).unwrap();
        std::fs::write(d.join("in.json"), "{}").unwrap();
        let other = d.join("sub").join("..").join("in.json");
        let e = check_output("--out", &other, &[("--config", &d.join("in.json"))])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("is --config") && e.contains("choose another --out"),
            "{e}"
        );
        // a file that does not exist yet, inside an input directory, named two ways
        let new = d.join("sub").join(".").join("new.csv");
        let e = check_output("--out", &new, &[("--checkpoint", &d.join("sub"))])
            .unwrap_err()
            .to_string();
        assert!(e.contains("lies inside --checkpoint"), "{e}");
        // different files, and a file beside (not inside) an input file
        check_output(
            "--out",
            &d.join("out.smg"),
            &[("--config", &d.join("in.json"))],
        )
        .unwrap();
        check_output(
            "--out",
            &d.join("in.json.smg"),
            &[("--config", &d.join("in.json"))],
        )
        .unwrap();
        assert_eq!(resolved(&d.join("a/../b")), resolved(d).join("b"));
    }
}
