import sys

from sitl_plant.process import main

sys.exit(main())
