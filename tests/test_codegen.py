"""The committed generated network step is what common/codegen.py produces now."""
from common.model import codegen


def test_generated_step_is_current():
    assert codegen.TARGET.read_text() == codegen.generate(), "run `python -m common.model.codegen`"


def test_layout_puts_the_genome_in_order():
    assert codegen.B1_0 - codegen.W1_0 == 144 and codegen.W2_0 - codegen.B1_0 == 12
    assert codegen.ETA0 + 9 - codegen.GENOME0 == 360
