# root_dir: the project checkout (or wherever you run from); data_dir: where datasets live.
root_dir: ${oc.env:EFFGRASP_ROOT,.}
data_dir: ${oc.env:EFFGRASP_DATA,${paths.root_dir}/data}
output_dir: ${hydra:runtime.output_dir}
