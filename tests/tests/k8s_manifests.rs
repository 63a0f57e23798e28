//! The Kubernetes manifests of `deploy/k8s`, rendered the way a cluster gets
//! them (`kubectl kustomize deploy/k8s/overlays/example`) and checked for the
//! wiring that `kubectl apply` does not check, or only a live cluster would
//! reveal: the expected objects exist; every volume mount names a volume;
//! every Secret and ConfigMap a pod uses is rendered (with the hash suffix
//! kustomize gives generated ones) or listed as external; Services select pods
//! and target their ports; probes, `--listen` flags and Prometheus annotations
//! agree with the declared ports; the learner reads every replay shard once;
//! remote actors write to an existing shard; co-located actors share the
//! replay's iceoryx2 volumes, uid and service prefix; credential files come
//! from read-only Secret mounts.
//!
//! Needs `kubectl` (its built-in kustomize renders) on PATH, or the `KUBECTL`
//! environment variable naming one. Without it the test fails: `.ci/run`
//! installs Debian's `kubernetes-client` when `kubectl` is missing.

use std::collections::{BTreeMap, BTreeSet};
use std::ffi::OsString;
use std::path::PathBuf;
use std::process::Command;
use std::sync::OnceLock;

use anyhow::{Context, bail};
use serde::Deserialize;
use yaml_serde::Value;

/// The overlay that is rendered, relative to the repository root.
const OVERLAY: &str = "deploy/k8s/overlays/example";

/// Objects the overlay must render, by kind and exact name.
const EXPECTED: &[(&str, &str)] = &[
    ("Service", "replay"),
    ("StatefulSet", "replay"),
    ("Service", "learner"),
    ("StatefulSet", "learner"),
    ("Deployment", "actor-dt-0-02"),
    ("Deployment", "actor-dt-0-005"),
];

/// Generated objects: kustomize names them `<name>-<hash of the content>`, so
/// a change to their content rolls the pods that use them.
const GENERATED: &[(&str, &str)] =
    &[("ConfigMap", "learner-config"), ("ConfigMap", "actor-config"), ("Secret", "stride-token")];

/// Which workload each Service must select, and nothing else.
const SERVICE_BACKENDS: &[(&str, &str)] = &[("replay", "StatefulSet replay"), ("learner", "StatefulSet learner")];

/// Secrets the manifests use but do not create: made with kubectl before
/// `kubectl apply` (docs/DEPLOY.md, "Secrets").
const EXTERNAL_SECRETS: &[&str] = &["stride-tls"];

/// ConfigMaps the manifests use but do not create.
const EXTERNAL_CONFIG_MAPS: &[&str] = &[];

/// Flags whose value is a credential file (it must come from a Secret).
const CREDENTIAL_FLAGS: &[&str] =
    &["--token-file", "--read-token-file", "--replay-token-file", "--tls-cert", "--tls-key", "--tls-ca"];

/// Config-file fields whose value is a credential file.
const CREDENTIAL_FIELDS: &[&str] =
    &["token_file", "read_token_file", "replay_token_file", "tls_cert", "tls_key", "tls_ca"];

/// The iceoryx2 service prefix of a replay or actor given none.
const DEFAULT_SERVICE_PREFIX: &str = "stride/default";

/// Where iceoryx2 keeps its state; every container talking iceoryx2 with the
/// replay must mount the replay's volume at both.
const ICEORYX2_PATHS: &[&str] = &["/dev/shm", "/tmp/iceoryx2"];

// ---------------------------------------------------------------- the model

/// One rendered object: the parts the checks read.
#[derive(Debug, Deserialize)]
struct Object {
    kind: String,
    metadata: Metadata,
    #[serde(default)]
    spec: Value,
    #[serde(default)]
    data: BTreeMap<String, String>,
}

#[derive(Debug, Deserialize)]
struct Metadata {
    name: String,
}

/// `spec` of a StatefulSet or Deployment.
#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct WorkloadSpec {
    replicas: Option<u64>,
    service_name: Option<String>,
    strategy: Option<Strategy>,
    template: PodTemplate,
    #[serde(default)]
    volume_claim_templates: Vec<ClaimTemplate>,
}

#[derive(Debug, Deserialize)]
struct Strategy {
    #[serde(rename = "type")]
    kind: Option<String>,
}

#[derive(Debug, Deserialize)]
struct ClaimTemplate {
    metadata: Metadata,
}

#[derive(Debug, Deserialize)]
struct PodTemplate {
    #[serde(default)]
    metadata: TemplateMetadata,
    spec: PodSpec,
}

#[derive(Debug, Default, Deserialize)]
struct TemplateMetadata {
    #[serde(default)]
    labels: BTreeMap<String, String>,
    #[serde(default)]
    annotations: BTreeMap<String, String>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct PodSpec {
    containers: Vec<Container>,
    #[serde(default)]
    init_containers: Vec<Container>,
    #[serde(default)]
    volumes: Vec<Volume>,
    #[serde(default)]
    image_pull_secrets: Vec<NameRef>,
    security_context: Option<SecurityContext>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct SecurityContext {
    run_as_user: Option<u64>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct Container {
    name: String,
    #[serde(default)]
    command: Vec<String>,
    #[serde(default)]
    args: Vec<String>,
    #[serde(default)]
    ports: Vec<ContainerPort>,
    #[serde(default)]
    volume_mounts: Vec<VolumeMount>,
    #[serde(default)]
    env: Vec<EnvVar>,
    #[serde(default)]
    env_from: Vec<EnvFrom>,
    readiness_probe: Option<Probe>,
    liveness_probe: Option<Probe>,
    startup_probe: Option<Probe>,
    security_context: Option<SecurityContext>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct ContainerPort {
    name: Option<String>,
    container_port: u16,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct VolumeMount {
    name: String,
    mount_path: String,
    #[serde(default)]
    read_only: bool,
    sub_path: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct EnvVar {
    value_from: Option<EnvSource>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct EnvSource {
    secret_key_ref: Option<NameRef>,
    config_map_key_ref: Option<NameRef>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct EnvFrom {
    secret_ref: Option<NameRef>,
    config_map_ref: Option<NameRef>,
}

#[derive(Debug, Deserialize)]
struct NameRef {
    name: String,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct Volume {
    name: String,
    secret: Option<SecretVolume>,
    config_map: Option<ConfigMapVolume>,
    empty_dir: Option<EmptyDir>,
    projected: Option<Projected>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct SecretVolume {
    secret_name: String,
    #[serde(default)]
    items: Vec<KeyToPath>,
}

#[derive(Debug, Deserialize)]
struct ConfigMapVolume {
    name: String,
    #[serde(default)]
    items: Vec<KeyToPath>,
}

#[derive(Debug, Deserialize)]
struct KeyToPath {
    key: String,
    path: String,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct EmptyDir {
    medium: Option<String>,
    size_limit: Option<Value>,
}

#[derive(Debug, Deserialize)]
struct Projected {
    #[serde(default)]
    sources: Vec<ProjectedSource>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct ProjectedSource {
    secret: Option<NameRef>,
    config_map: Option<NameRef>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct Probe {
    grpc: Option<ProbePort>,
    http_get: Option<ProbePort>,
    tcp_socket: Option<ProbePort>,
}

#[derive(Debug, Deserialize)]
struct ProbePort {
    port: PortRef,
}

/// A port by number or by the name of a container port.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
enum PortRef {
    Number(u16),
    Name(String),
}

impl std::fmt::Display for PortRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PortRef::Number(number) => write!(f, "{number}"),
            PortRef::Name(name) => write!(f, "{name}"),
        }
    }
}

/// `spec` of a Service.
#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct ServiceSpec {
    #[serde(rename = "clusterIP")]
    cluster_ip: Option<String>,
    #[serde(default)]
    selector: BTreeMap<String, String>,
    #[serde(default)]
    ports: Vec<ServicePort>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct ServicePort {
    port: u16,
    target_port: Option<PortRef>,
}

/// A StatefulSet or Deployment.
#[derive(Debug)]
struct Workload {
    kind: String,
    name: String,
    spec: WorkloadSpec,
}

impl Workload {
    /// `StatefulSet replay`: how failure messages name it.
    fn id(&self) -> String {
        format!("{} {}", self.kind, self.name)
    }

    fn pod(&self) -> &PodSpec {
        &self.spec.template.spec
    }

    /// Containers and init containers.
    fn containers(&self) -> impl Iterator<Item = &Container> {
        self.pod().containers.iter().chain(&self.pod().init_containers)
    }

    fn container(&self, name: &str) -> anyhow::Result<&Container> {
        self.containers().find(|c| c.name == name).with_context(|| format!("{}: no container {name}", self.id()))
    }

    fn volume(&self, name: &str) -> Option<&Volume> {
        self.pod().volumes.iter().find(|v| v.name == name)
    }

    /// The uid a container runs as: its own `runAsUser`, else the pod's.
    fn run_as_user(&self, container: &Container) -> Option<u64> {
        let pod = self.pod().security_context.as_ref().and_then(|s| s.run_as_user);
        container.security_context.as_ref().and_then(|s| s.run_as_user).or(pod)
    }
}

/// Everything `kubectl kustomize` rendered.
#[derive(Debug, Default)]
struct Manifests {
    /// (kind, name) of every object.
    objects: Vec<(String, String)>,
    workloads: Vec<Workload>,
    services: Vec<(String, ServiceSpec)>,
    /// ConfigMap name → its data.
    config_maps: BTreeMap<String, BTreeMap<String, String>>,
}

impl Manifests {
    fn has(&self, kind: &str, name: &str) -> bool {
        self.objects.iter().any(|(k, n)| k == kind && n == name)
    }

    fn workload(&self, kind: &str, name: &str) -> anyhow::Result<&Workload> {
        self.workloads
            .iter()
            .find(|w| w.kind == kind && w.name == name)
            .with_context(|| format!("{kind} {name}: not among the rendered objects"))
    }

    fn service(&self, name: &str) -> anyhow::Result<&ServiceSpec> {
        self.services
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, spec)| spec)
            .with_context(|| format!("Service {name}: not among the rendered objects"))
    }

    /// The Deployments that run at least one actor container.
    fn actor_deployments(&self) -> impl Iterator<Item = &Workload> {
        self.workloads.iter().filter(|w| w.kind == "Deployment" && w.containers().any(is_actor))
    }
}

// ---------------------------------------------------------------- rendering

fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The overlay rendered and parsed once for every test.
fn rendered() -> anyhow::Result<&'static Manifests> {
    static RENDERED: OnceLock<Result<Manifests, String>> = OnceLock::new();
    RENDERED.get_or_init(|| render().map_err(|e| format!("{e:#}"))).as_ref().map_err(|e| anyhow::anyhow!("{e}"))
}

fn render() -> anyhow::Result<Manifests> {
    let overlay = repo_root().join(OVERLAY);
    let kubectl = std::env::var_os("KUBECTL").unwrap_or_else(|| OsString::from("kubectl"));
    let shown = kubectl.to_string_lossy().into_owned();
    let output = match Command::new(kubectl).arg("kustomize").arg(&overlay).output() {
        Ok(output) => output,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => bail!(
            "`{shown}` not found: this test renders deploy/k8s with `kubectl kustomize`. Install kubectl \
             (`.ci/run` installs Debian's kubernetes-client when kubectl is not on PATH) or set KUBECTL \
             to a kubectl binary"
        ),
        Err(e) => bail!("running `{shown} kustomize {}`: {e}", overlay.display()),
    };
    if !output.status.success() {
        bail!(
            "`{shown} kustomize {}` failed ({}):\n{}",
            overlay.display(),
            output.status,
            String::from_utf8_lossy(&output.stderr)
        );
    }
    let yaml = String::from_utf8(output.stdout).context("kubectl kustomize printed non-UTF-8 output")?;
    parse(&yaml)
}

fn parse(yaml: &str) -> anyhow::Result<Manifests> {
    let mut manifests = Manifests::default();
    for (i, document) in yaml_serde::Deserializer::from_str(yaml).enumerate() {
        let value = Value::deserialize(document).with_context(|| format!("rendered YAML, document {i}"))?;
        if value.is_null() {
            continue;
        }
        let object: Object =
            yaml_serde::from_value(value).with_context(|| format!("rendered YAML, document {i}: kind, metadata"))?;
        let id = format!("{} {}", object.kind, object.metadata.name);
        match object.kind.as_str() {
            "StatefulSet" | "Deployment" => {
                let spec: WorkloadSpec = yaml_serde::from_value(object.spec).with_context(|| format!("{id}: spec"))?;
                let (kind, name) = (object.kind.clone(), object.metadata.name.clone());
                manifests.workloads.push(Workload { kind, name, spec });
            }
            "Service" => {
                let spec: ServiceSpec = yaml_serde::from_value(object.spec).with_context(|| format!("{id}: spec"))?;
                manifests.services.push((object.metadata.name.clone(), spec));
            }
            "ConfigMap" => {
                manifests.config_maps.insert(object.metadata.name.clone(), object.data);
            }
            _ => {}
        }
        manifests.objects.push((object.kind, object.metadata.name));
    }
    Ok(manifests)
}

// ---------------------------------------------------------------- helpers

/// Fails with every problem found, one per line, under the check's name.
fn ensure_none(check: &str, problems: &[String]) -> anyhow::Result<()> {
    if problems.is_empty() {
        return Ok(());
    }
    bail!("{check}: {} problem(s)\n  {}", problems.len(), problems.join("\n  "))
}

/// `name` is `base` plus the `-<hash>` suffix kustomize gives generated objects.
fn has_hash_suffix(name: &str, base: &str) -> bool {
    name.strip_prefix(base)
        .and_then(|rest| rest.strip_prefix('-'))
        .is_some_and(|hash| !hash.is_empty() && hash.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit()))
}

/// Every value of `flag` in `args` (`--flag value` or `--flag=value`).
fn flag_values<'a>(args: &'a [String], flag: &str) -> Vec<&'a str> {
    let mut values = Vec::new();
    let mut iter = args.iter();
    while let Some(arg) = iter.next() {
        if arg == flag {
            if let Some(value) = iter.next() {
                values.push(value.as_str());
            }
        } else if let Some(value) = arg.strip_prefix(flag).and_then(|rest| rest.strip_prefix('=')) {
            values.push(value);
        }
    }
    values
}

/// The port of a `host:port` or `scheme://host:port` address.
fn port_of(address: &str) -> Option<u16> {
    address.rsplit_once(':').and_then(|(_, port)| port.parse().ok())
}

/// A container that runs an actor: `stride actor …` or `python -m stride_actor …`.
fn is_actor(container: &Container) -> bool {
    container.args.first().is_some_and(|a| a == "actor")
        || container.command.iter().chain(&container.args).any(|a| a == "stride_actor")
}

/// The container declares `port` (by number or by name).
fn declares_port(container: &Container, port: &PortRef) -> bool {
    container.ports.iter().any(|p| match port {
        PortRef::Number(number) => p.container_port == *number,
        PortRef::Name(name) => p.name.as_deref() == Some(name.as_str()),
    })
}

/// The number of the container port called `name`.
fn named_port(container: &Container, name: &str) -> Option<u16> {
    container.ports.iter().find(|p| p.name.as_deref() == Some(name)).map(|p| p.container_port)
}

/// The volume mounted at exactly `path`.
fn mount_at<'c>(container: &'c Container, path: &str) -> Option<&'c str> {
    container.volume_mounts.iter().find(|m| m.mount_path == path).map(|m| m.name.as_str())
}

/// The mount that provides the file `path`, and the file's name inside the
/// volume: a `subPath` mount at exactly `path`, or a directory mount above it.
fn file_in_mount<'c>(container: &'c Container, path: &'c str) -> Option<(&'c VolumeMount, &'c str)> {
    container.volume_mounts.iter().find_map(|mount| {
        if mount.mount_path == path {
            return mount.sub_path.as_deref().map(|sub| (mount, sub));
        }
        path.strip_prefix(mount.mount_path.as_str()).and_then(|rest| rest.strip_prefix('/')).map(|file| (mount, file))
    })
}

/// The text of the config file a container is given with `--config`, when it
/// comes from a rendered ConfigMap.
fn config_file<'m>(manifests: &'m Manifests, workload: &Workload, container: &Container) -> Option<&'m str> {
    let path = *flag_values(&container.args, "--config").last()?;
    let (mount, file) = file_in_mount(container, path)?;
    let config_map = workload.volume(&mount.name)?.config_map.as_ref()?;
    let key = if config_map.items.is_empty() {
        file
    } else {
        config_map.items.iter().find(|item| item.path == file)?.key.as_str()
    };
    manifests.config_maps.get(&config_map.name)?.get(key).map(String::as_str)
}

/// The string value of a top-level `key = "value"` line of a TOML file
/// (before its first table).
fn toml_string(text: &str, key: &str) -> Option<String> {
    text.lines().map(str::trim).take_while(|line| !line.starts_with('[')).find_map(|line| {
        let (k, v) = line.split_once('=')?;
        (k.trim() == key).then(|| v.trim().trim_matches('"').to_owned())
    })
}

/// Ok when `path` is a file of a Secret volume mounted in the container.
fn secret_file(workload: &Workload, container: &Container, path: &str) -> Result<(), String> {
    let Some((mount, file)) = file_in_mount(container, path) else {
        return Err("no volume is mounted at its directory".to_owned());
    };
    let Some(secret) = workload.volume(&mount.name).and_then(|v| v.secret.as_ref()) else {
        return Err(format!("volume {} mounted at {} is not a Secret", mount.name, mount.mount_path));
    };
    if !secret.items.is_empty() && !secret.items.iter().any(|item| item.path == file) {
        let paths: Vec<&str> = secret.items.iter().map(|item| item.path.as_str()).collect();
        return Err(format!("Secret volume {} holds only {paths:?}", mount.name));
    }
    Ok(())
}

/// The Secrets and ConfigMaps a pod uses: (kind, name, where in the pod).
fn references(pod: &PodSpec) -> Vec<(&'static str, &str, String)> {
    let mut refs = Vec::new();
    for volume in &pod.volumes {
        if let Some(secret) = &volume.secret {
            refs.push(("Secret", secret.secret_name.as_str(), format!("volumes {}", volume.name)));
        }
        if let Some(config_map) = &volume.config_map {
            refs.push(("ConfigMap", config_map.name.as_str(), format!("volumes {}", volume.name)));
        }
        for source in volume.projected.iter().flat_map(|p| &p.sources) {
            if let Some(secret) = &source.secret {
                refs.push(("Secret", secret.name.as_str(), format!("volumes {} (projected)", volume.name)));
            }
            if let Some(config_map) = &source.config_map {
                refs.push(("ConfigMap", config_map.name.as_str(), format!("volumes {} (projected)", volume.name)));
            }
        }
    }
    for secret in &pod.image_pull_secrets {
        refs.push(("Secret", secret.name.as_str(), "imagePullSecrets".to_owned()));
    }
    for container in pod.containers.iter().chain(&pod.init_containers) {
        let place = format!("container {} env", container.name);
        for source in container.env.iter().filter_map(|e| e.value_from.as_ref()) {
            if let Some(secret) = &source.secret_key_ref {
                refs.push(("Secret", secret.name.as_str(), place.clone()));
            }
            if let Some(config_map) = &source.config_map_key_ref {
                refs.push(("ConfigMap", config_map.name.as_str(), place.clone()));
            }
        }
        for source in &container.env_from {
            if let Some(secret) = &source.secret_ref {
                refs.push(("Secret", secret.name.as_str(), format!("container {} envFrom", container.name)));
            }
            if let Some(config_map) = &source.config_map_ref {
                refs.push(("ConfigMap", config_map.name.as_str(), format!("container {} envFrom", container.name)));
            }
        }
    }
    refs
}

/// `https://<pod>.<serviceName>:<grpc port>` of every replay shard, in ordinal order.
fn shard_addresses(manifests: &Manifests) -> anyhow::Result<Vec<String>> {
    let replay = manifests.workload("StatefulSet", "replay")?;
    let replicas = replay.spec.replicas.unwrap_or(1);
    let service = replay.spec.service_name.as_deref().context("StatefulSet replay: spec.serviceName is missing")?;
    let container = replay.container("replay")?;
    let port = named_port(container, "grpc").context("StatefulSet replay container replay: no port named grpc")?;
    Ok((0..replicas).map(|i| format!("https://{}-{i}.{service}:{port}", replay.name)).collect())
}

// ---------------------------------------------------------------- checks

#[test]
fn renders_the_expected_objects() -> anyhow::Result<()> {
    let manifests = rendered()?;
    let mut problems = Vec::new();
    for &(kind, name) in EXPECTED {
        if !manifests.has(kind, name) {
            problems.push(format!("{kind} {name}: not rendered"));
        }
    }
    for &(kind, base) in GENERATED {
        if !manifests.objects.iter().any(|(k, n)| k == kind && has_hash_suffix(n, base)) {
            problems.push(format!("{kind} {base}-<hash>: not rendered (generators add a content hash to the name)"));
        }
    }
    let replay_service = manifests.service("replay")?;
    if replay_service.cluster_ip.as_deref() != Some("None") {
        problems.push(format!(
            "Service replay: spec.clusterIP is {:?}, want None (headless: one DNS name per shard, replay-<i>.replay)",
            replay_service.cluster_ip
        ));
    }
    let replay = manifests.workload("StatefulSet", "replay")?;
    if replay.spec.service_name.as_deref() != Some("replay") {
        problems.push(format!(
            "StatefulSet replay: spec.serviceName is {:?}, want the headless Service replay",
            replay.spec.service_name
        ));
    }
    if replay.spec.replicas.unwrap_or(1) < 2 {
        problems.push("StatefulSet replay: spec.replicas < 2, the example runs two shards".to_owned());
    }
    ensure_none("rendered objects", &problems)
}

#[test]
fn every_volume_mount_names_a_volume() -> anyhow::Result<()> {
    let manifests = rendered()?;
    let mut problems = Vec::new();
    for workload in &manifests.workloads {
        let mut volumes: BTreeSet<&str> = workload.pod().volumes.iter().map(|v| v.name.as_str()).collect();
        volumes.extend(workload.spec.volume_claim_templates.iter().map(|c| c.metadata.name.as_str()));
        for container in workload.containers() {
            for mount in &container.volume_mounts {
                if !volumes.contains(mount.name.as_str()) {
                    problems.push(format!(
                        "{} container {}: volumeMounts {} (at {}) names no volume or volumeClaimTemplate",
                        workload.id(),
                        container.name,
                        mount.name,
                        mount.mount_path
                    ));
                }
            }
        }
    }
    ensure_none("volume mounts", &problems)
}

#[test]
fn every_referenced_secret_and_config_map_exists() -> anyhow::Result<()> {
    let manifests = rendered()?;
    let mut problems = Vec::new();
    for workload in &manifests.workloads {
        for (kind, name, place) in references(workload.pod()) {
            let external = if kind == "Secret" { EXTERNAL_SECRETS } else { EXTERNAL_CONFIG_MAPS };
            if !manifests.has(kind, name) && !external.contains(&name) {
                problems.push(format!(
                    "{} {place}: {kind} {name} is neither rendered nor listed as external \
                     (EXTERNAL_SECRETS / EXTERNAL_CONFIG_MAPS)",
                    workload.id()
                ));
            }
        }
    }
    ensure_none("Secret and ConfigMap references", &problems)
}

#[test]
fn config_map_file_mounts_name_one_of_its_keys() -> anyhow::Result<()> {
    let manifests = rendered()?;
    let mut problems = Vec::new();
    for workload in &manifests.workloads {
        for container in workload.containers() {
            for mount in &container.volume_mounts {
                let Some(sub_path) = &mount.sub_path else { continue };
                let Some(config_map) = workload.volume(&mount.name).and_then(|v| v.config_map.as_ref()) else {
                    continue;
                };
                let Some(data) = manifests.config_maps.get(&config_map.name) else { continue };
                let files: Vec<&str> = if config_map.items.is_empty() {
                    data.keys().map(String::as_str).collect()
                } else {
                    config_map.items.iter().map(|item| item.path.as_str()).collect()
                };
                if !files.contains(&sub_path.as_str()) {
                    problems.push(format!(
                        "{} container {}: volumeMounts {} subPath {sub_path} is not a file of ConfigMap {} ({files:?})",
                        workload.id(),
                        container.name,
                        mount.name,
                        config_map.name
                    ));
                }
            }
        }
    }
    ensure_none("ConfigMap file mounts", &problems)
}

#[test]
fn services_select_their_pods_and_target_their_ports() -> anyhow::Result<()> {
    let manifests = rendered()?;
    let mut problems = Vec::new();
    for (name, service) in &manifests.services {
        if service.selector.is_empty() {
            problems.push(format!("Service {name}: spec.selector is empty"));
            continue;
        }
        let selected: Vec<&Workload> = manifests
            .workloads
            .iter()
            .filter(|w| service.selector.iter().all(|(k, v)| w.spec.template.metadata.labels.get(k) == Some(v)))
            .collect();
        let ids: Vec<String> = selected.iter().map(|w| w.id()).collect();
        if let Some(&(_, backend)) = SERVICE_BACKENDS.iter().find(|&&(service_name, _)| service_name == name.as_str())
            && ids != [backend]
        {
            problems.push(format!("Service {name}: spec.selector matches {ids:?}, want only {backend}"));
        }
        if selected.is_empty() {
            problems.push(format!("Service {name}: spec.selector {:?} matches no pod template", service.selector));
        }
        for port in &service.ports {
            let target = port.target_port.clone().unwrap_or(PortRef::Number(port.port));
            for workload in &selected {
                if !workload.pod().containers.iter().any(|c| declares_port(c, &target)) {
                    problems.push(format!(
                        "Service {name}: port {} targetPort {target} is no container port of {}",
                        port.port,
                        workload.id()
                    ));
                }
            }
        }
    }
    ensure_none("Service selectors and ports", &problems)
}

#[test]
fn services_listen_and_probe_on_their_declared_ports() -> anyhow::Result<()> {
    let manifests = rendered()?;
    let mut problems = Vec::new();
    // (workload, container, flag, name of the container port it must match)
    let listeners = [
        ("replay", "--listen", "grpc"),
        ("replay", "--metrics-listen", "metrics"),
        ("replay", "--health-listen", "health"),
        ("learner", "--listen", "grpc"),
        ("learner", "--metrics-listen", "metrics"),
        ("learner", "--health-listen", "health"),
    ];
    for (name, flag, port_name) in listeners {
        let workload = manifests.workload("StatefulSet", name)?;
        let container = workload.container(name)?;
        let listen = flag_values(&container.args, flag);
        let declared = named_port(container, port_name);
        if listen.len() != 1 || listen.first().copied().and_then(port_of) != declared || declared.is_none() {
            problems.push(format!(
                "{} container {name}: {flag} {listen:?} does not listen on the port named {port_name} ({declared:?})",
                workload.id()
            ));
        }
        let exposed = listen.first().is_some_and(|a| !a.starts_with("127.") && !a.starts_with("localhost"));
        let secured =
            ["--token-file", "--tls-cert", "--tls-key"].iter().all(|f| !flag_values(&container.args, f).is_empty());
        if flag == "--listen" && exposed && !secured {
            problems.push(format!(
                "{} container {name}: --listen {listen:?} beyond loopback needs --token-file, --tls-cert and --tls-key \
                 (the service refuses to start otherwise)",
                workload.id()
            ));
        }
        // The kubelet's probes hit the plaintext health port, the one `--health-listen` serves.
        if flag == "--health-listen" {
            let health = listen.first().copied().and_then(port_of);
            let probes = [
                ("readinessProbe", &container.readiness_probe),
                ("livenessProbe", &container.liveness_probe),
                ("startupProbe", &container.startup_probe),
            ];
            for (which, probe) in probes {
                let wanted = which != "startupProbe" || name == "replay";
                match probe.as_ref().and_then(|p| p.grpc.as_ref()) {
                    Some(grpc) if health.is_some_and(|h| grpc.port == PortRef::Number(h)) => {}
                    Some(grpc) => problems.push(format!(
                        "{} container {name}: {which}.grpc.port {} is not the --health-listen port {health:?}",
                        workload.id(),
                        grpc.port
                    )),
                    None if wanted => problems.push(format!(
                        "{} container {name}: no {which} with grpc on the --health-listen port",
                        workload.id()
                    )),
                    None => {}
                }
            }
        }
    }
    // Any probe of any container targets a port that container declares.
    for workload in &manifests.workloads {
        for container in workload.containers() {
            let probes = [
                ("readinessProbe", &container.readiness_probe),
                ("livenessProbe", &container.liveness_probe),
                ("startupProbe", &container.startup_probe),
            ];
            for (which, probe) in probes {
                let Some(probe) = probe else { continue };
                let port =
                    probe.grpc.as_ref().or(probe.http_get.as_ref()).or(probe.tcp_socket.as_ref()).map(|p| &p.port);
                match port {
                    Some(port) if declares_port(container, port) => {}
                    Some(port) => problems.push(format!(
                        "{} container {}: {which} port {port} is not a declared container port",
                        workload.id(),
                        container.name
                    )),
                    None => problems.push(format!(
                        "{} container {}: {which} has no grpc, httpGet or tcpSocket port",
                        workload.id(),
                        container.name
                    )),
                }
            }
        }
    }
    ensure_none("listen addresses and probes", &problems)
}

#[test]
fn metrics_annotations_name_the_metrics_port() -> anyhow::Result<()> {
    let manifests = rendered()?;
    let mut problems = Vec::new();
    for name in ["replay", "learner"] {
        let workload = manifests.workload("StatefulSet", name)?;
        let container = workload.container(name)?;
        let annotations = &workload.spec.template.metadata.annotations;
        let scraped = annotations.get("prometheus.io/scrape").is_some_and(|v| v == "true");
        let port = annotations.get("prometheus.io/port").and_then(|p| p.parse::<u16>().ok());
        if !scraped || port.is_none() || port != named_port(container, "metrics") {
            problems.push(format!(
                "{}: spec.template.metadata.annotations prometheus.io/scrape {:?}, prometheus.io/port {:?}, \
                 want \"true\" and the port named metrics {:?}",
                workload.id(),
                annotations.get("prometheus.io/scrape"),
                annotations.get("prometheus.io/port"),
                named_port(container, "metrics")
            ));
        }
    }
    ensure_none("Prometheus annotations", &problems)
}

#[test]
fn learner_reads_every_replay_shard_once() -> anyhow::Result<()> {
    let manifests = rendered()?;
    let shards = shard_addresses(manifests)?;
    let learner = manifests.workload("StatefulSet", "learner")?;
    let container = learner.container("learner")?;
    let given = flag_values(&container.args, "--replay");
    let mut problems = Vec::new();
    for shard in &shards {
        let times = given.iter().filter(|g| **g == shard.as_str()).count();
        if times != 1 {
            problems.push(format!(
                "StatefulSet learner container learner: args give --replay {shard} {times} times, want once"
            ));
        }
    }
    for &address in &given {
        if !shards.iter().any(|s| s == address) {
            problems.push(format!(
                "StatefulSet learner container learner: --replay {address} is no replay shard (the shards: {shards:?})"
            ));
        }
    }
    ensure_none("the learner's replay shards", &problems)
}

#[test]
fn remote_actors_write_to_an_existing_shard() -> anyhow::Result<()> {
    let manifests = rendered()?;
    let shards = shard_addresses(manifests)?;
    let mut problems = Vec::new();
    let mut remote = 0;
    for workload in manifests.actor_deployments() {
        for container in workload.containers().filter(|c| is_actor(c)) {
            remote += 1;
            let replays = flag_values(&container.args, "--replay");
            if replays.len() != 1 {
                problems.push(format!(
                    "{} container {}: {} --replay addresses, want one shard",
                    workload.id(),
                    container.name,
                    replays.len()
                ));
            }
            for address in replays {
                if !shards.iter().any(|s| s == address) {
                    problems.push(format!(
                        "{} container {}: --replay {address} is no replay shard (the shards: {shards:?})",
                        workload.id(),
                        container.name
                    ));
                }
            }
        }
        // The actor id is in the pod template: never two pods of it at once.
        if workload.spec.replicas.unwrap_or(1) != 1 {
            problems.push(format!(
                "{}: spec.replicas {:?}, want 1 (one pod per actor id)",
                workload.id(),
                workload.spec.replicas
            ));
        }
        let strategy = workload.spec.strategy.as_ref().and_then(|s| s.kind.as_deref());
        if strategy != Some("Recreate") {
            problems.push(format!(
                "{}: spec.strategy.type {strategy:?}, want Recreate (a rolling update runs two pods of one actor id)",
                workload.id()
            ));
        }
    }
    if remote == 0 {
        problems.push("no Deployment runs a remote actor".to_owned());
    }
    ensure_none("remote actors", &problems)
}

#[test]
fn actor_ids_are_unique_per_shard() -> anyhow::Result<()> {
    let manifests = rendered()?;
    let shards = shard_addresses(manifests)?;
    let replay = manifests.workload("StatefulSet", "replay")?;
    let mut problems = Vec::new();
    for shard in &shards {
        // actor id → the container that uses it on this shard
        let mut ids: BTreeMap<&str, String> = BTreeMap::new();
        let colocated = replay.containers().filter(|c| is_actor(c)).map(|c| (replay, c));
        let remote = manifests
            .actor_deployments()
            .flat_map(|w| w.containers().filter(|c| is_actor(c)).map(move |c| (w, c)))
            .filter(|(_, c)| flag_values(&c.args, "--replay").contains(&shard.as_str()));
        for (workload, container) in colocated.chain(remote) {
            let who = format!("{} container {}", workload.id(), container.name);
            for id in flag_values(&container.args, "--actor-id") {
                if let Some(other) = ids.insert(id, who.clone()) {
                    problems.push(format!("{shard}: actor id {id} is used by {other} and by {who}"));
                }
            }
        }
    }
    ensure_none("actor ids", &problems)
}

#[test]
fn colocated_actors_share_the_replays_iceoryx2_volumes() -> anyhow::Result<()> {
    let manifests = rendered()?;
    let replay = manifests.workload("StatefulSet", "replay")?;
    let server = replay.container("replay")?;
    let actors: Vec<&Container> = replay.containers().filter(|c| is_actor(c)).collect();
    let mut problems = Vec::new();
    if actors.is_empty() {
        problems.push("StatefulSet replay: no co-located actor container".to_owned());
    }
    for &path in ICEORYX2_PATHS {
        let Some(volume) = mount_at(server, path) else {
            problems.push(format!("StatefulSet replay container replay: no volume mounted at {path}"));
            continue;
        };
        let in_memory = replay
            .volume(volume)
            .and_then(|v| v.empty_dir.as_ref())
            .is_some_and(|e| e.medium.as_deref() == Some("Memory") && e.size_limit.is_some());
        if !in_memory {
            problems.push(format!(
                "StatefulSet replay volumes {volume} (at {path}): want an emptyDir with medium Memory and a sizeLimit"
            ));
        }
        for actor in &actors {
            if mount_at(actor, path) != Some(volume) {
                problems.push(format!(
                    "StatefulSet replay container {}: must mount volume {volume} at {path} like the replay container",
                    actor.name
                ));
            }
        }
    }
    // iceoryx2 creates its files and shared memory owner-only: one uid for all.
    let uid = replay.run_as_user(server);
    if uid.is_none() {
        problems.push("StatefulSet replay container replay: no runAsUser (pod or container)".to_owned());
    }
    let prefix = flag_values(&server.args, "--service-prefix").last().copied().unwrap_or(DEFAULT_SERVICE_PREFIX);
    for actor in &actors {
        if replay.run_as_user(actor) != uid {
            problems.push(format!(
                "StatefulSet replay container {}: runs as uid {:?}, the replay as {uid:?} (iceoryx2 files are owner-only)",
                actor.name,
                replay.run_as_user(actor)
            ));
        }
        let actor_prefix = flag_values(&actor.args, "--service-prefix")
            .last()
            .copied()
            .map(str::to_owned)
            .or_else(|| config_file(manifests, replay, actor).and_then(|text| toml_string(text, "service_prefix")))
            .unwrap_or_else(|| DEFAULT_SERVICE_PREFIX.to_owned());
        if actor_prefix != prefix {
            problems.push(format!(
                "StatefulSet replay container {}: publishes under service prefix {actor_prefix}, the replay reads {prefix}",
                actor.name
            ));
        }
    }
    ensure_none("co-located actors", &problems)
}

#[test]
fn credential_files_come_from_read_only_secret_mounts() -> anyhow::Result<()> {
    let manifests = rendered()?;
    let mut problems = Vec::new();
    for workload in &manifests.workloads {
        for container in workload.containers() {
            let id = format!("{} container {}", workload.id(), container.name);
            for mount in &container.volume_mounts {
                let secret = workload.volume(&mount.name).is_some_and(|v| v.secret.is_some() || v.projected.is_some());
                let credentials = mount.mount_path.starts_with("/etc/stride/tls")
                    || mount.mount_path.starts_with("/etc/stride/token");
                if (secret || credentials) && !mount.read_only {
                    problems
                        .push(format!("{id}: volumeMounts {} at {} must be readOnly", mount.name, mount.mount_path));
                }
            }
            let config = config_file(manifests, workload, container);
            let mut files: Vec<(String, String)> = Vec::new();
            for &flag in CREDENTIAL_FLAGS {
                files.extend(flag_values(&container.args, flag).into_iter().map(|v| (flag.to_owned(), v.to_owned())));
            }
            for &field in CREDENTIAL_FIELDS {
                if let Some(value) = config.and_then(|text| toml_string(text, field)) {
                    files.push((format!("{field} (config)"), value));
                }
            }
            for (source, path) in &files {
                if let Err(why) = secret_file(workload, container, path) {
                    problems.push(format!("{id}: {source} {path}: {why}"));
                }
            }
            // An https:// address is verified against a CA: the learner has only
            // the config field tls_ca, actors also --tls-ca.
            let https = ["--replay", "--learner"]
                .iter()
                .flat_map(|flag| flag_values(&container.args, flag))
                .any(|address| address.starts_with("https://"));
            let has_ca = files.iter().any(|(source, _)| source == "--tls-ca" || source.starts_with("tls_ca"));
            if https && !has_ca {
                problems.push(format!("{id}: https:// addresses but no CA (--tls-ca, or tls_ca in its --config)"));
            }
        }
    }
    ensure_none("credential files", &problems)
}
