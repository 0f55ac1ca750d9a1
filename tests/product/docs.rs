//! The documentation tells the truth about the code: every configuration key is in the
//! configuration reference, and no page or code comment names an issue or a commit.

use serde::de::{self, DeserializeOwned, IntoDeserializer, Visitor};
use std::cell::RefCell;
use std::collections::BTreeSet;
use swarm_tests::root;

/// A deserializer that produces nothing but records every struct field it is asked for, as a
/// dotted path (`run.tau`; arrays of tables without brackets: `failures.crash.at`). It hands
/// each field a neutral value (0, false, "", the first enum variant, a one-element list), so
/// it reaches every nested table whatever the values mean.
struct Keys<'a> {
    path: String,
    keys: &'a RefCell<BTreeSet<String>>,
}

#[derive(Debug)]
struct Stop(String);

impl std::fmt::Display for Stop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for Stop {}
impl de::Error for Stop {
    fn custom<T: std::fmt::Display>(msg: T) -> Self {
        Stop(msg.to_string())
    }
}

impl<'a> Keys<'a> {
    fn at(&self, field: &str) -> Keys<'a> {
        let path = if self.path.is_empty() {
            field.to_string()
        } else {
            format!("{}.{field}", self.path)
        };
        Keys {
            path,
            keys: self.keys,
        }
    }
}

/// The fields of one struct, each once, with a recording deserializer for its value.
struct Fields<'a> {
    keys: Keys<'a>,
    fields: std::slice::Iter<'static, &'static str>,
    current: &'static str,
}

impl<'de> de::MapAccess<'de> for Fields<'_> {
    type Error = Stop;
    fn next_key_seed<K: de::DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, Stop> {
        match self.fields.next() {
            Some(f) => {
                self.current = f;
                seed.deserialize(f.into_deserializer()).map(Some)
            }
            None => Ok(None),
        }
    }
    fn next_value_seed<V: de::DeserializeSeed<'de>>(&mut self, seed: V) -> Result<V::Value, Stop> {
        seed.deserialize(self.keys.at(self.current))
    }
}

/// A one-element list.
struct One<'a>(Option<Keys<'a>>);

impl<'de> de::SeqAccess<'de> for One<'_> {
    type Error = Stop;
    fn next_element_seed<T: de::DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, Stop> {
        match self.0.take() {
            Some(k) => seed.deserialize(k).map(Some),
            None => Ok(None),
        }
    }
}

/// The first variant of an enum.
struct First<'a>(Keys<'a>, &'static str);

impl<'de, 'a> de::EnumAccess<'de> for First<'a> {
    type Error = Stop;
    type Variant = Keys<'a>;
    fn variant_seed<V: de::DeserializeSeed<'de>>(
        self,
        seed: V,
    ) -> Result<(V::Value, Keys<'a>), Stop> {
        Ok((seed.deserialize(self.1.into_deserializer())?, self.0))
    }
}

impl<'de> de::VariantAccess<'de> for Keys<'_> {
    type Error = Stop;
    fn unit_variant(self) -> Result<(), Stop> {
        Ok(())
    }
    fn newtype_variant_seed<T: de::DeserializeSeed<'de>>(self, seed: T) -> Result<T::Value, Stop> {
        seed.deserialize(self)
    }
    fn tuple_variant<V: Visitor<'de>>(self, _len: usize, v: V) -> Result<V::Value, Stop> {
        v.visit_seq(One(Some(self)))
    }
    fn struct_variant<V: Visitor<'de>>(
        self,
        fields: &'static [&'static str],
        v: V,
    ) -> Result<V::Value, Stop> {
        de::Deserializer::deserialize_struct(self, "", fields, v)
    }
}

impl<'de> de::Deserializer<'de> for Keys<'_> {
    type Error = Stop;
    fn deserialize_any<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Stop> {
        v.visit_u64(0)
    }
    fn deserialize_bool<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Stop> {
        v.visit_bool(false)
    }
    fn deserialize_f64<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Stop> {
        v.visit_f64(0.0)
    }
    fn deserialize_f32<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Stop> {
        v.visit_f32(0.0)
    }
    fn deserialize_str<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Stop> {
        v.visit_str("")
    }
    fn deserialize_string<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Stop> {
        v.visit_string(String::new())
    }
    fn deserialize_option<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Stop> {
        v.visit_some(self)
    }
    fn deserialize_seq<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Stop> {
        v.visit_seq(One(Some(self)))
    }
    fn deserialize_tuple<V: Visitor<'de>>(self, len: usize, v: V) -> Result<V::Value, Stop> {
        // fixed-size arrays ([f64; 2]) want every element
        struct All<'a>(Keys<'a>, usize);
        impl<'de> de::SeqAccess<'de> for All<'_> {
            type Error = Stop;
            fn next_element_seed<T: de::DeserializeSeed<'de>>(
                &mut self,
                seed: T,
            ) -> Result<Option<T::Value>, Stop> {
                if self.1 == 0 {
                    return Ok(None);
                }
                self.1 -= 1;
                seed.deserialize(Keys {
                    path: self.0.path.clone(),
                    keys: self.0.keys,
                })
                .map(Some)
            }
        }
        v.visit_seq(All(self, len))
    }
    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        fields: &'static [&'static str],
        v: V,
    ) -> Result<V::Value, Stop> {
        for f in fields {
            self.keys.borrow_mut().insert(self.at(f).path);
        }
        v.visit_map(Fields {
            keys: self,
            fields: fields.iter(),
            current: "",
        })
    }
    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _name: &'static str,
        variants: &'static [&'static str],
        v: V,
    ) -> Result<V::Value, Stop> {
        let first = variants.first().copied().unwrap_or("");
        v.visit_enum(First(self, first))
    }
    fn deserialize_map<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Stop> {
        // free-form tables (e.g. `[lab]` as the engine sees it): no keys of their own
        v.visit_map(de::value::MapDeserializer::new(
            std::iter::empty::<((), ())>(),
        ))
    }
    serde::forward_to_deserialize_any! {
        i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 char bytes byte_buf unit unit_struct
        newtype_struct tuple_struct identifier ignored_any
    }
}

/// Every struct field reachable from `T`, as dotted paths under `prefix`.
fn keys_of<T: DeserializeOwned>(prefix: &str) -> BTreeSet<String> {
    let keys = RefCell::new(BTreeSet::new());
    let _ = T::deserialize(Keys {
        path: prefix.into(),
        keys: &keys,
    });
    keys.into_inner()
}

#[test]
fn every_configuration_key_is_in_the_configuration_reference() {
    let doc = std::fs::read_to_string(root().join("docs/configuration.md")).unwrap();
    let mut keys = keys_of::<swarm_engine::config::Config>("");
    keys.extend(keys_of::<swarm_hardware::lab::LabConfig>("lab"));
    // expanded before deserialization, so no struct holds it
    keys.insert("controller.preset".into());
    assert!(
        keys.len() > 100 && keys.contains("run.tau") && keys.contains("failures.crash.at"),
        "the key walk reached too little: {keys:?}"
    );
    let missing: Vec<&String> = keys
        .iter()
        // a table is documented by its section heading (`[controller]`)
        .filter(|k| !doc.contains(&format!("`{k}`")) && !doc.contains(&format!("[{k}]")))
        .collect();
    assert!(
        missing.is_empty(),
        "docs/configuration.md does not document {} key(s): {missing:?}",
        missing.len()
    );
}

/// Files of the repository under `dir` whose names end in one of `exts`.
fn files(dir: &str, exts: &[&str]) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root().join(dir)];
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                if !p.ends_with("target") {
                    stack.push(p);
                }
            } else if exts.iter().any(|x| p.to_string_lossy().ends_with(x)) {
                out.push(p);
            }
        }
    }
    out
}

#[test]
fn no_page_or_comment_names_an_issue_or_a_commit() {
    let issue = |l: &str| {
        let l = l.to_lowercase();
        ["issue ", "issues ", "(issue"].iter().any(|w| {
            l.match_indices(w).any(|(i, m)| {
                l[i + m.len()..]
                    .chars()
                    .next()
                    .is_some_and(|c| c.is_ascii_digit())
            })
        })
    };
    // a 7-40 digit hex word with at least one letter and one digit: a commit hash
    let hash = |l: &str| {
        l.split(|c: char| !c.is_ascii_alphanumeric()).any(|w| {
            (7..=40).contains(&w.len())
                && w.chars()
                    .all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase())
                && w.chars().any(|c| c.is_ascii_digit())
                && w.chars().any(|c| c.is_ascii_alphabetic())
        })
    };
    let mut found = Vec::new();
    let mut pages = files("docs", &[".md"]);
    pages.push(root().join("README.md"));
    for p in &pages {
        for (n, l) in std::fs::read_to_string(p).unwrap().lines().enumerate() {
            if issue(l) || hash(l) {
                found.push(format!("{}:{}: {l}", p.display(), n + 1));
            }
        }
    }
    for dir in ["crates", "apps", "tests", "tools/bench", "examples"] {
        for p in files(dir, &[".rs"]) {
            for (n, l) in std::fs::read_to_string(&p).unwrap().lines().enumerate() {
                let t = l.trim_start();
                // upstream sources are cited by their repository's commit
                let upstream = t.contains("elisa3_remote_library") || t.contains("github.com");
                if (t.starts_with("//") && (issue(t) || (hash(t) && !upstream)))
                    || (t.starts_with("//") && t.contains(concat!("SPEC", ".md")))
                {
                    found.push(format!("{}:{}: {l}", p.display(), n + 1));
                }
            }
        }
    }
    assert!(
        found.is_empty(),
        "{} line(s):\n{}",
        found.len(),
        found.join("\n")
    );
}
