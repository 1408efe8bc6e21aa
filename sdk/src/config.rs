use serde::de::DeserializeOwned;

use crate::PluginError;

/// One key of a plugin's configuration, for `oodtool plugins --describe`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigKey {
    pub name: String,
    /// A short type name: `integer`, `number`, `string`, `boolean`, or an enumeration such as `"flat" | "ivf"`.
    pub ty: String,
    /// The default, as JSON.
    pub default: String,
    pub meaning: String,
}

impl ConfigKey {
    pub fn new(name: &str, ty: &str, default: &str, meaning: &str) -> Self {
        ConfigKey {
            name: name.to_owned(),
            ty: ty.to_owned(),
            default: default.to_owned(),
            meaning: meaning.to_owned(),
        }
    }
}

/// Parses a JSON config into the plugin's config type.
///
/// Pair it with `#[serde(deny_unknown_fields, default)]` on the config struct:
/// an unknown key or a value of the wrong type becomes a `Config` error whose
/// message names the key.
pub fn parse_config<C: DeserializeOwned>(json: &str) -> Result<C, PluginError> {
    let json = if json.trim().is_empty() { "{}" } else { json };
    let mut de = serde_json::Deserializer::from_str(json);
    serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        let msg = e.into_inner().to_string();
        // serde_json appends " at line L column C", which means nothing to a
        // user who typed `--config k=20`.
        let msg = match msg.rfind(" at line ") {
            Some(pos) => msg[..pos].to_owned(),
            None => msg,
        };
        if path.is_empty() || path == "." || msg.contains(&format!("`{path}`")) {
            PluginError::new(crate::ErrorKind::Config, msg)
        } else {
            PluginError::config(&path, msg)
        }
    })
}
