//! Which coordination method a run uses: a name from the registry in `methods/`, and the
//! settings given to it. What a method is (its local problems, whether `w` holds
//! prices, which settings it reads) comes from its registration.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use subsystem_node::local::LocalKind;

use super::methods::{self, Registration};
use super::options::Continuation;
use crate::error::{Error, Result};

/// A setting that only some methods read. A method's registration names those it uses;
/// [`CoordinationOptions::validate`](super::CoordinationOptions::validate) refuses the
/// others, with the method named.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Setting {
    /// `depth`: the history depth of Anderson acceleration.
    Depth,
    /// `krylov`: the largest Krylov subspace of a Newton–Krylov update.
    Krylov,
    /// `omega`: the damping of the fixed-point map `w + omega e`.
    Omega,
    /// `continuation`: the proximal continuation.
    Continuation,
}

impl Setting {
    /// Every setting.
    pub const ALL: [Setting; 4] = [
        Setting::Depth,
        Setting::Krylov,
        Setting::Omega,
        Setting::Continuation,
    ];

    /// The setting's name (its command-line option without `--`, for the continuation
    /// the stem of its three).
    pub fn name(self) -> &'static str {
        match self {
            Setting::Depth => "depth",
            Setting::Krylov => "krylov",
            Setting::Omega => "omega",
            Setting::Continuation => "continuation",
        }
    }
}

/// The settings given to a method; `None` leaves the method's default.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodSettings {
    /// History depth of Anderson acceleration.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<usize>,
    /// Largest Krylov subspace per Newton–Krylov update.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub krylov: Option<usize>,
    /// Damping `omega` of the fixed-point map.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub omega: Option<f64>,
}

/// A coordination method (docs/model.md "Coordination") and the settings given to it. In JSON (the
/// coordinator's `--options-json`) `"gradient"` or `{"anderson": {"depth": 5}}`.
#[derive(Clone, Copy, Serialize)]
#[serde(into = "MethodForm")]
pub struct Method {
    registration: &'static Registration,
    /// The settings given to the method.
    pub settings: MethodSettings,
}

impl Method {
    /// The registered method called `name`, with its defaults.
    pub fn named(name: &str) -> Result<Self> {
        methods::REGISTRY
            .iter()
            .find(|r| r.name == name)
            .map(|registration| Self::from(*registration))
            .ok_or_else(|| Error::Setting {
                field: "method".into(),
                reason: format!(
                    "no method `{name}` (the methods: {})",
                    Self::all().map(|m| m.name()).collect::<Vec<_>>().join(", ")
                ),
            })
    }

    /// Every registered method, with its defaults.
    pub fn all() -> impl Iterator<Item = Method> {
        methods::REGISTRY.iter().map(|r| Self::from(*r))
    }

    /// With the Anderson history depth `depth`.
    pub fn with_depth(mut self, depth: usize) -> Self {
        self.settings.depth = Some(depth);
        self
    }

    /// With at most `krylov` Krylov vectors per update.
    pub fn with_krylov(mut self, krylov: usize) -> Self {
        self.settings.krylov = Some(krylov);
        self
    }

    /// With the damping `omega`.
    pub fn with_omega(mut self, omega: f64) -> Self {
        self.settings.omega = Some(omega);
        self
    }

    /// With `settings` instead of those given so far.
    pub fn with_settings(mut self, settings: MethodSettings) -> Self {
        self.settings = settings;
        self
    }

    /// The method's name on the command line and in results.
    pub fn name(&self) -> &'static str {
        self.registration.name
    }

    /// What the method does, in one line (its `--method` help).
    pub fn help(&self) -> &'static str {
        self.registration.help
    }

    /// Which local problem the arms solve under this method.
    pub fn local_kind(&self) -> LocalKind {
        self.registration.kind
    }

    /// Whether the method predicts prices.
    pub fn has_prices(&self) -> bool {
        self.registration.prices
    }

    /// The most Krylov vectors an update builds, for a method that reads `krylov`.
    pub fn krylov(&self) -> Option<usize> {
        self.uses(Setting::Krylov).then(|| {
            self.settings
                .krylov
                .unwrap_or(super::methods::newton::DEFAULT_KRYLOV)
        })
    }

    /// The Anderson history depth, for a method that reads `depth`.
    pub fn depth(&self) -> Option<usize> {
        self.uses(Setting::Depth).then(|| {
            self.settings
                .depth
                .unwrap_or(super::methods::anderson::DEFAULT_DEPTH)
        })
    }

    /// Whether the method reads `setting`.
    pub fn uses(&self, setting: Setting) -> bool {
        self.registration.uses.contains(&setting)
    }

    /// The continuation a method runs with unless told otherwise: the default one for the
    /// methods that use one (those with object-aware local problems); none for the
    /// others (price-only local problems are stationary points, and `paper` reproduces
    /// the printed scheme).
    pub fn default_continuation(&self) -> Option<Continuation> {
        self.uses(Setting::Continuation).then(Continuation::default)
    }

    /// The method as command-line options: its name and every setting given to it
    /// (`paper --omega 1`).
    pub fn command_line(&self) -> String {
        let mut line = self.name().to_string();
        let s = &self.settings;
        for (setting, value) in [
            (Setting::Depth, s.depth.map(|v| v.to_string())),
            (Setting::Krylov, s.krylov.map(|v| v.to_string())),
            (Setting::Omega, s.omega.map(|v| v.to_string())),
        ] {
            if let Some(value) = value {
                line.push_str(&format!(" --{} {value}", setting.name()));
            }
        }
        line
    }

    pub(crate) fn registration(&self) -> &'static Registration {
        self.registration
    }
}

impl From<&'static Registration> for Method {
    fn from(registration: &'static Registration) -> Self {
        Self {
            registration,
            settings: MethodSettings::default(),
        }
    }
}

impl Default for Method {
    /// Newton–Krylov: it beats Anderson on every scenario measured (see ARCHITECTURE.md).
    fn default() -> Self {
        Self::from(methods::DEFAULT)
    }
}

impl PartialEq for Method {
    fn eq(&self, other: &Self) -> bool {
        self.name() == other.name() && self.settings == other.settings
    }
}

impl std::fmt::Debug for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Method")
            .field("name", &self.name())
            .field("settings", &self.settings)
            .finish()
    }
}

/// The JSON of a [`Method`]: its name alone, or its name with the settings given.
#[derive(Serialize)]
#[serde(untagged)]
enum MethodForm {
    Name(String),
    Tagged(BTreeMap<String, MethodSettings>),
}

/// Reads either form, so that a wrong setting is named (`invalid type: string "ten",
/// expected usize`) instead of "no variant matched", as an untagged enum would say.
impl<'de> Deserialize<'de> for Method {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_any(MethodVisitor)
    }
}

struct MethodVisitor;

impl<'de> serde::de::Visitor<'de> for MethodVisitor {
    type Value = Method;

    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a method name, or an object {name: settings} with one entry")
    }

    fn visit_str<E: serde::de::Error>(self, name: &str) -> Result<Method, E> {
        Method::named(name).map_err(E::custom)
    }

    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<Method, A::Error> {
        use serde::de::Error as _;
        let Some((name, settings)) = map.next_entry::<String, MethodSettings>()? else {
            return Err(A::Error::custom("one method expected, got none"));
        };
        if map.next_key::<String>()?.is_some() {
            return Err(A::Error::custom("one method expected, got several"));
        }
        Ok(Method::named(&name)
            .map_err(A::Error::custom)?
            .with_settings(settings))
    }
}

impl From<Method> for MethodForm {
    fn from(method: Method) -> Self {
        if method.settings == MethodSettings::default() {
            MethodForm::Name(method.name().into())
        } else {
            MethodForm::Tagged(BTreeMap::from([(method.name().into(), method.settings)]))
        }
    }
}
