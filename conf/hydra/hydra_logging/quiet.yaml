# The launching process of a sweep: warnings only (the sweep prints its own header, one line per cell
# and a summary). `hydra/hydra_logging=default` brings back Hydra's "#k : tasks=..." launch lines.
version: 1
formatters:
  simple:
    format: "[%(asctime)s][HYDRA] %(message)s"
handlers:
  console:
    class: logging.StreamHandler
    formatter: simple
    stream: ext://sys.stdout
root:
  level: WARNING
  handlers: [console]
disable_existing_loggers: false
