# Where the project finds its data. Empty means the default; ADAFIT_DATA_ROOT and ADAFIT_CACHE
# (environment variables) take precedence over these.
data_root:        # default: ../shared/data beside the project
cache:            # default: .cache/ in the project
