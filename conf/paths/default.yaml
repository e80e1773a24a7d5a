# Every path derives from the project root (PROJECT_ROOT env var, else the repository this
# package was installed from), so no machine fact lives in committed config.
root_dir: ${oc.env:PROJECT_ROOT,${drope.project_root:}}
data_dir: ${paths.root_dir}/data
log_dir: ${paths.root_dir}/logs
output_dir: ${hydra:runtime.output_dir}
work_dir: ${hydra:runtime.cwd}
