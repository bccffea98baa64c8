from movitd.backoff import Backoff


def test_waits_double_up_to_the_cap_and_start_over_after_a_success():
    b = Backoff(0.5, 3.0)
    assert [b.next() for _ in range(5)] == [0.5, 1.0, 2.0, 3.0, 3.0]
    b.reset()
    assert b.next() == 0.5
