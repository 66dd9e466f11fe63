//! Wavefront MTL reading: each material's diffuse colour (`Kd`) and diffuse texture
//! (`map_Kd`, with its options skipped). Other statements are ignored.

use std::fs;
use std::io::ErrorKind;
use std::path::Path;

use crate::obj::Named;
use crate::AssetError;

/// One `newmtl` block.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Material {
    pub name: String,
    /// `Kd r g b`, if given.
    pub diffuse: Option<[f32; 3]>,
    /// The texture file name as written after `map_Kd` (options removed, trimmed).
    pub diffuse_map: Option<Named>,
}

/// Reads the MTL file at `path`. A missing file is reported as `Ok(None)` so the caller
/// can name the OBJ line that referred to it.
pub(crate) fn read(path: &Path) -> Result<Option<Vec<Material>>, AssetError> {
    match fs::read(path) {
        Ok(bytes) => parse(&String::from_utf8_lossy(&bytes), path).map(Some),
        Err(e) if e.kind() == ErrorKind::NotFound => Ok(None),
        Err(e) => Err(AssetError::io("read", path, e)),
    }
}

/// Parses MTL `text`; `path` only names the file in errors.
pub(crate) fn parse(text: &str, path: &Path) -> Result<Vec<Material>, AssetError> {
    let error = |line: usize, message: String| AssetError::MtlParse {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut materials: Vec<Material> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let statement = raw.split('#').next().unwrap_or("").trim();
        let (keyword, rest) = statement
            .split_once(char::is_whitespace)
            .unwrap_or((statement, ""));
        let rest = rest.trim();
        match keyword {
            "newmtl" => materials.push(Material {
                name: rest.to_string(),
                diffuse: None,
                diffuse_map: None,
            }),
            "Kd" | "map_Kd" => {
                let Some(material) = materials.last_mut() else {
                    return Err(error(
                        line,
                        format!("`{keyword}` before any `newmtl`; expected `newmtl <name>` first"),
                    ));
                };
                if keyword == "Kd" {
                    material.diffuse = Some(parse_colour(rest).ok_or_else(|| {
                        error(
                            line,
                            format!(
                                "expected `Kd r g b` with three numbers in 0..1, found '{rest}'"
                            ),
                        )
                    })?);
                } else {
                    let name = map_file_name(rest).ok_or_else(|| {
                        error(
                            line,
                            format!("expected `map_Kd [options] <file>`, found '{rest}'"),
                        )
                    })?;
                    material.diffuse_map = Some(Named { name, line });
                }
            }
            _ => {}
        }
    }
    Ok(materials)
}

fn parse_colour(rest: &str) -> Option<[f32; 3]> {
    let values: Vec<f32> = rest
        .split_whitespace()
        .map(|t| t.parse::<f32>().ok().filter(|x| x.is_finite()))
        .collect::<Option<_>>()?;
    match values.as_slice() {
        [r, g, b] => Some([*r, *g, *b].map(|c| c.clamp(0.0, 1.0))),
        [grey] => Some([grey.clamp(0.0, 1.0); 3]),
        _ => None,
    }
}

/// The file name of a texture map statement: the text after the options, trimmed.
/// Options (MTL spec): `-blendu/-blendv/-cc/-clamp on|off`, `-bm/-boost/-texres x`,
/// `-imfchan c`, `-mm base gain`, `-o/-s/-t u [v [w]]`.
fn map_file_name(rest: &str) -> Option<String> {
    let mut remaining = rest.trim_start();
    while let Some(option) = remaining.strip_prefix('-') {
        let (flag, _) = option
            .split_once(char::is_whitespace)
            .unwrap_or((option, ""));
        let (min_args, max_args) = match flag {
            "blendu" | "blendv" | "cc" | "clamp" | "bm" | "boost" | "texres" | "imfchan" => (1, 1),
            "mm" => (2, 2),
            "o" | "s" | "t" => (1, 3),
            // Not an option: a file name starting with '-'.
            _ => break,
        };
        remaining = skip_token(remaining);
        for k in 0..max_args {
            let token = remaining.split_whitespace().next()?;
            let numeric = token.parse::<f64>().is_ok();
            if k >= min_args && !numeric {
                break;
            }
            remaining = skip_token(remaining);
        }
    }
    let name = remaining.trim();
    (!name.is_empty()).then(|| name.to_string())
}

/// `text` without its first whitespace-separated token and the whitespace after it.
fn skip_token(text: &str) -> &str {
    let text = text.trim_start();
    let end = text.find(char::is_whitespace).unwrap_or(text.len());
    text[end..].trim_start()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ycb_style_mtl_with_trailing_space() {
        let text = "newmtl material_0\n# shader_type beckmann\nmap_Kd texture_map.jpg \n\n";
        let m = parse(text, Path::new("t.mtl")).unwrap();
        assert_eq!(m.len(), 1);
        assert_eq!(
            m[0].diffuse_map,
            Some(Named {
                name: "texture_map.jpg".into(),
                line: 3
            })
        );
    }

    #[test]
    fn map_options_are_skipped() {
        let cases = [
            ("tex.png", "tex.png"),
            ("-s 1 1 1 -o 0 0 tex.png", "tex.png"),
            ("-clamp on -bm 0.5 my tex.png", "my tex.png"),
            ("-mm 0 1 -imfchan r -texres 512 a.jpg", "a.jpg"),
            ("-s 2 tex.png", "tex.png"),
            ("-weird.png", "-weird.png"),
        ];
        for (rest, want) in cases {
            assert_eq!(map_file_name(rest).as_deref(), Some(want), "{rest}");
        }
        assert_eq!(map_file_name("-s 1 1 1"), None);
    }

    #[test]
    fn bad_lines_name_their_line() {
        let err = parse("Kd 1 1 1\n", Path::new("/m/a.mtl")).unwrap_err();
        assert!(err.to_string().contains("/m/a.mtl line 1"), "{err}");
        let err = parse("newmtl a\nKd 1 x 1\n", Path::new("/m/a.mtl")).unwrap_err();
        assert!(err.to_string().contains("line 2"), "{err}");
        let m = parse("newmtl a\nKd 0.5 0.25 2\n", Path::new("a.mtl")).unwrap();
        assert_eq!(m[0].diffuse, Some([0.5, 0.25, 1.0]));
    }
}
