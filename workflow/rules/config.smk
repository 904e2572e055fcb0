# Read the config files strictly before Snakemake does: a duplicate key (which would silently drop a
# session) or an alias bomb (which would hang the merge of the config) stops here with one line.
import sys

from allanflow.config import ConfigError, read_yaml

for path in ["config.yaml", *workflow.overwrite_configfiles]:
    try:
        read_yaml(path)
    except ConfigError as err:
        print(err, file=sys.stderr)
        sys.exit(1)
