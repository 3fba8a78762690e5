run:
  dir: outputs/${task_name}/${now:%Y-%m-%d_%H-%M-%S}
sweep:
  dir: multirun/${task_name}/${now:%Y-%m-%d_%H-%M-%S}
  subdir: ${hydra.job.num}
job:
  chdir: false
job_logging:
  root:
    level: INFO
  # Logs go to stderr, so that a command's stdout holds only its result (effgrasp-predict prints JSON).
  handlers:
    console:
      stream: ext://sys.stderr
