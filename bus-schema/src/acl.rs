//! The access-control list of a `--secure` run, derived from the key layout of [`crate::keys::RunKeys`].
//!
//! The router denies by default; each credential is allowed exactly what its role needs: a participant
//! speaks only on its own `act/`, `state/` and `leave/` keys and hears only its own turn and the events;
//! only the GM issues turns and events and serves `gm/**`; a tap reads. zenoh checks declarations
//! (subscriber, queryable, liveliness token and its queries) as well as data, and checks both what enters
//! the router from a session (ingress) and what the router hands it (egress), so both are listed.

use crate::ids::ParticipantName;
use crate::keys::RunKeys;
use serde_json::{json, Value};

/// What one credential of a run may do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Grant {
    /// The game master.
    Gm,
    /// A participant of the scenario.
    Participant(ParticipantName),
    /// A newcomer admitted by the operator: a participant that may also ask `gm/join` to enter the party.
    Newcomer(ParticipantName),
    /// A read-only observer: `d2a tap`, and the launcher's progress display when it joins another router.
    Tap,
    /// Another router of the same party (all of it: the rules are enforced where each session enters).
    Router,
}

impl Grant {
    /// The zenoh user name of this grant's credential.
    pub fn user(&self) -> String {
        match self {
            Grant::Gm => "gm".into(),
            Grant::Participant(n) | Grant::Newcomer(n) => format!("agent.{n}"),
            Grant::Tap => "tap".into(),
            Grant::Router => "router".into(),
        }
    }
}

/// The common name (CN) of a router's TLS certificate. A router that opens a link presents its user and
/// password, but the router it links to presents none: on that side, the other router is known by its
/// certificate (mutual TLS), whose CN must be this.
pub const ROUTER_CERT_NAME: &str = "d2a-router";

const ALL_MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

struct Rules {
    id: String,
    rules: Vec<Value>,
}

impl Rules {
    fn allow(&mut self, flow: &str, messages: &[&str], keys: &[String]) {
        let id = format!("{}-{}", self.id, self.rules.len());
        self.rules.push(json!({
            "id": id, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": keys,
        }));
    }
}

fn rules_of(grant: &Grant, keys: &RunKeys, id: &str) -> Vec<Value> {
    let mut r = Rules { id: id.to_owned(), rules: Vec::new() };
    let all = keys.all();
    // Who subscribes or serves what is not a secret, and sessions need it to route: every member may be told.
    r.allow("egress", &["declare_subscriber", "declare_queryable"], std::slice::from_ref(&all));
    let gm_alive = keys.alive_role(crate::ids::Role::Gm);
    match grant {
        Grant::Gm => {
            r.allow("ingress", &["put"], &[keys.turn_all(), keys.event()]);
            r.allow("ingress", &["declare_subscriber"], &[keys.act_all(), keys.leave_all(), keys.state_all()]);
            r.allow("egress", &["put"], &[keys.act_all(), keys.leave_all(), keys.state_all()]);
            let gm_keys = keys.all().replace("**", "gm/**");
            r.allow("ingress", &["declare_queryable", "reply"], std::slice::from_ref(&gm_keys));
            r.allow("egress", &["query"], &[gm_keys]);
            r.allow("ingress", &["liveliness_token"], &[gm_alive]);
            let alive = keys.all().replace("**", "alive/**");
            r.allow("ingress", &["declare_liveliness_subscriber", "liveliness_query"], std::slice::from_ref(&alive));
            r.allow("egress", &["liveliness_token"], &[alive]);
        }
        Grant::Participant(name) | Grant::Newcomer(name) => {
            r.allow("ingress", &["put"], &[keys.act(name), keys.state(name), keys.leave(name)]);
            r.allow("ingress", &["declare_subscriber"], &[keys.turn(name), keys.event()]);
            r.allow("egress", &["put"], &[keys.turn(name), keys.event()]);
            let mut queries = vec![keys.gm_history(name), keys.gm_turn(name), keys.gm_status()];
            if matches!(grant, Grant::Newcomer(_)) {
                queries.push(keys.gm_join());
            }
            r.allow("ingress", &["query"], &queries);
            r.allow("egress", &["reply"], &queries);
            let own = keys.all().replace("**", &format!("alive/agent/{name}/*"));
            r.allow("ingress", &["liveliness_token"], &[own]);
            r.allow("ingress", &["declare_liveliness_subscriber", "liveliness_query"], std::slice::from_ref(&gm_alive));
            r.allow("egress", &["liveliness_token"], &[gm_alive]);
        }
        Grant::Tap => {
            r.allow("ingress", &["declare_subscriber"], std::slice::from_ref(&all));
            r.allow("egress", &["put"], std::slice::from_ref(&all));
            r.allow("ingress", &["query"], &[keys.gm_status()]);
            r.allow("egress", &["reply"], &[keys.gm_status()]);
            let alive = keys.all().replace("**", "alive/**");
            r.allow("ingress", &["declare_liveliness_subscriber", "liveliness_query"], std::slice::from_ref(&alive));
            r.allow("egress", &["liveliness_token"], &[alive]);
        }
        Grant::Router => {
            let everything = [format!("{}/**", crate::keys::ROOT)];
            r.allow("ingress", &ALL_MESSAGES, &everything);
            r.allow("egress", &ALL_MESSAGES, &everything);
        }
    }
    r.rules
}

/// zenoh's `access_control` section for a router of run `keys` whose credentials are `grants`: default deny,
/// one subject per credential's user name, and the rules of its grant.
pub fn access_control(keys: &RunKeys, grants: &[Grant]) -> Value {
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for (i, grant) in grants.iter().enumerate() {
        let id = format!("g{i}");
        let mine = rules_of(grant, keys, &id);
        let rule_ids: Vec<Value> = mine.iter().map(|r| r["id"].clone()).collect();
        rules.extend(mine);
        subjects.push(json!({"id": id, "usernames": [grant.user()]}));
        let mut of = vec![json!(id)];
        if *grant == Grant::Router {
            let by_cert = format!("{id}-cert");
            subjects.push(json!({"id": by_cert, "cert_common_names": [ROUTER_CERT_NAME]}));
            of.push(json!(by_cert));
        }
        policies.push(json!({"id": format!("{id}-policy"), "rules": rule_ids, "subjects": of}));
    }
    json!({
        "enabled": true, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ids::RunId;

    fn allowed(acl: &Value, user: &str, flow: &str, message: &str) -> Vec<String> {
        let subject = acl["subjects"].as_array().unwrap().iter().find(|s| s["usernames"][0] == user).unwrap();
        let policy = acl["policies"].as_array().unwrap().iter().find(|p| p["subjects"][0] == subject["id"]).unwrap();
        let ids: Vec<&Value> = policy["rules"].as_array().unwrap().iter().collect();
        acl["rules"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| ids.contains(&&r["id"]))
            .filter(|r| r["flows"][0] == flow && r["messages"].as_array().unwrap().iter().any(|m| m == message))
            .flat_map(|r| r["key_exprs"].as_array().unwrap().iter().map(|k| k.as_str().unwrap().to_owned()))
            .collect()
    }

    #[test]
    fn a_participant_puts_only_its_own_keys_and_only_the_gm_serves_gm() {
        let keys = RunKeys::new(RunId::new("r1").unwrap());
        let bob = ParticipantName::new("Bob").unwrap();
        let acl = access_control(&keys, &[Grant::Gm, Grant::Participant(bob.clone()), Grant::Tap]);
        assert_eq!(acl["default_permission"], "deny");
        assert_eq!(
            allowed(&acl, "agent.Bob", "ingress", "put"),
            ["d2a/r1/act/Bob", "d2a/r1/state/Bob", "d2a/r1/leave/Bob"]
        );
        assert_eq!(allowed(&acl, "agent.Bob", "ingress", "declare_subscriber"), ["d2a/r1/turn/Bob", "d2a/r1/event"]);
        assert!(allowed(&acl, "agent.Bob", "ingress", "declare_queryable").is_empty());
        assert!(allowed(&acl, "agent.Bob", "ingress", "reply").is_empty());
        assert_eq!(
            allowed(&acl, "agent.Bob", "ingress", "query"),
            ["d2a/r1/gm/history/Bob", "d2a/r1/gm/turn/Bob", "d2a/r1/gm/status"],
            "its own history and turn only, and no join"
        );
        assert_eq!(allowed(&acl, "gm", "ingress", "declare_queryable"), ["d2a/r1/gm/**"]);
        assert_eq!(allowed(&acl, "gm", "ingress", "liveliness_token"), ["d2a/r1/alive/gm/**"]);
        assert!(allowed(&acl, "tap", "ingress", "put").is_empty(), "a tap only reads");
        let routers = access_control(&keys, &[Grant::Router]);
        let by_cert =
            routers["subjects"].as_array().unwrap().iter().find(|s| s["cert_common_names"][0] == ROUTER_CERT_NAME);
        assert!(by_cert.is_some(), "the router a link is opened to knows the other by its certificate");
        let dora = access_control(&keys, &[Grant::Newcomer(ParticipantName::new("Dora").unwrap())]);
        assert!(allowed(&dora, "agent.Dora", "ingress", "query").contains(&"d2a/r1/gm/join".to_owned()));
    }
}
