//! The MJCF of a scene: one object on a mocap body (its whole mesh, or one geom per
//! chunk) and the agent's mocap body carrying the cameras, with lights and the render
//! options (MUJOCO.md sections 4 and 5). Pure string building.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use object_assets::ObjectAsset;

use crate::EnvConfig;

/// The mesh asset name of the whole mesh, or of chunk `i`.
fn mesh_name(i: usize, chunked: bool) -> String {
    if chunked {
        format!("object_{i}")
    } else {
        "object".into()
    }
}

fn xml_escape(path: &Path) -> String {
    path.display()
        .to_string()
        .replace('&', "&amp;")
        .replace('"', "&quot;")
        .replace('<', "&lt;")
}

/// The MJCF for one object and the agent's cameras: the mesh of `asset` as one geom, or,
/// with `chunks`, one mesh geom per chunk file (see [`crate::chunks`]). Paths are
/// absolute, so the XML compiles from wherever it is written.
pub(crate) fn scene_xml(
    config: &EnvConfig,
    asset: &ObjectAsset,
    chunks: Option<&[PathBuf]>,
) -> String {
    let mesh_files: Vec<&Path> = match chunks {
        Some(files) => files.iter().map(PathBuf::as_path).collect(),
        None => vec![asset.mesh_obj.as_path()],
    };
    let chunked = chunks.is_some();
    let mut xml = String::new();
    write_head(&mut xml, config, &asset.name);
    write_assets(&mut xml, asset, &mesh_files, chunked);
    xml.push_str("  <worldbody>\n");
    write_light(&mut xml, config);
    write_object_body(&mut xml, mesh_files.len(), chunked);
    write_agent_body(&mut xml, config);
    xml.push_str("  </worldbody>\n</mujoco>\n");
    xml
}

/// The model's head up to the opening `<asset>`: compiler, statistic and the visual
/// options (offscreen size, clip planes, headlight).
fn write_head(xml: &mut String, config: &EnvConfig, name: &str) {
    let (offwidth, offheight) = config.offscreen_size();
    let l = &config.lighting;
    let _ = write!(
        xml,
        r#"<mujoco model="tbs-{name}">
  <compiler angle="radian"/>
  <statistic extent="1" center="0 0 0"/>
  <visual>
    <global offwidth="{offwidth}" offheight="{offheight}"/>
    <quality offsamples="0"/>
    <map znear="{znear}" zfar="{zfar}"/>
    <headlight ambient="{a} {a} {a}" diffuse="{d} {d} {d}" specular="0 0 0"/>
  </visual>
  <asset>
"#,
        znear = config.znear_m,
        zfar = config.zfar_m,
        a = l.headlight_ambient,
        d = l.headlight_diffuse,
    );
}

/// The asset entries and the closing `</asset>`: one mesh per file of `mesh_files`,
/// the texture if `asset` has one, and the object's material.
fn write_assets(xml: &mut String, asset: &ObjectAsset, mesh_files: &[&Path], chunked: bool) {
    for (i, file) in mesh_files.iter().enumerate() {
        let _ = writeln!(
            xml,
            r#"    <mesh name="{}" file="{}"/>"#,
            mesh_name(i, chunked),
            xml_escape(file)
        );
    }
    let [r, g, b, alpha] = asset.rgba;
    match &asset.texture_png {
        Some(png) => {
            let _ = writeln!(
                xml,
                r#"    <texture name="texture" type="2d" file="{}"/>
    <material name="object" texture="texture" rgba="{r} {g} {b} {alpha}" specular="0" shininess="0"/>"#,
                xml_escape(png)
            );
        }
        None => {
            let _ = writeln!(
                xml,
                r#"    <material name="object" rgba="{r} {g} {b} {alpha}" specular="0" shininess="0"/>"#
            );
        }
    }
    xml.push_str("  </asset>\n");
}

/// The configured directional light, if any.
fn write_light(xml: &mut String, config: &EnvConfig) {
    if let Some(light) = &config.lighting.directional_light {
        let _ = writeln!(
            xml,
            r#"    <light directional="true" pos="{} {} {}" dir="{} {} {}" diffuse="{d} {d} {d}" specular="{s} {s} {s}" castshadow="false"/>"#,
            light.position[0],
            light.position[1],
            light.position[2],
            light.direction[0],
            light.direction[1],
            light.direction[2],
            d = light.diffuse,
            s = light.specular,
        );
    }
}

/// The object's mocap body with one mesh geom per mesh asset.
fn write_object_body(xml: &mut String, mesh_count: usize, chunked: bool) {
    xml.push_str("    <body name=\"object\" mocap=\"true\">\n");
    for i in 0..mesh_count {
        let _ = writeln!(
            xml,
            r#"      <geom type="mesh" mesh="{}" material="object" contype="0" conaffinity="0"/>"#,
            mesh_name(i, chunked)
        );
    }
    xml.push_str("    </body>\n");
}

/// The agent's mocap body with one camera per sensor, in the configured order.
fn write_agent_body(xml: &mut String, config: &EnvConfig) {
    xml.push_str("    <body name=\"agent\" mocap=\"true\">\n");
    for sensor in &config.sensors {
        let [x, y, z] = sensor.offset_m;
        let _ = writeln!(
            xml,
            r#"      <camera name="{}" pos="{x} {y} {z}" fovy="{}"/>"#,
            sensor.id,
            sensor.fovy_deg()
        );
    }
    xml.push_str("    </body>\n");
}
