# The cells of a sweep: everything (Lightning's and MLflow's notices, Python warnings) goes to each
# cell's log file, <sweep dir>/<job>/train.log; the console gets errors only, and the sweep prints
# one line per finished cell. `hydra/job_logging=default` brings the cells' chatter back.
version: 1
formatters:
  simple:
    format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
handlers:
  console:
    class: logging.StreamHandler
    formatter: simple
    stream: ext://sys.stdout
    level: ERROR
  file:
    class: logging.FileHandler
    formatter: simple
    filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
root:
  level: INFO
  handlers: [console, file]
disable_existing_loggers: false
