"""Array bookkeeping of the vectorised path: the node sets of transmissions.

Messages of one loop with the same stamp are one transmission of the union of their nodes
(see :mod:`mati_monitor.monitor.core`). Node sets are bit sets of node *slots* (a channel's
node position, ``ChannelState.slot``), int64 in the arrays.
"""

import numpy as np

__all__ = ['node_sets']


def node_sets(slot_of: list[int], open_mask: int, open_chans: list[int], chans: np.ndarray,
              fresh: np.ndarray, shared: np.ndarray,
              senders: np.ndarray) -> tuple[np.ndarray, int, list[int], np.ndarray | None]:
    """The node bit set of each new transmission of a block (its stamp's messages joined).

    Parameters
    ----------
    slot_of : list of int
        Node slot of each channel.
    open_mask, open_chans : int, list of int
        The open transmission before the block: its node set (0: none, or closed) and the
        channels that carried it.
    chans : numpy.ndarray of int
        Channel of each message of the block.
    fresh, shared : numpy.ndarray of bool
        Per message: a new transmission; a valid message with the stamp of the last one.
    senders : numpy.ndarray of int
        Channel of each new transmission (``chans[fresh]``).

    Returns
    -------
    masks : numpy.ndarray of int64
        The node set of each new transmission.
    open_mask, open_chans : int, list of int
        The open transmission from before, with the messages of the block that join it.
    number : numpy.ndarray of int or None
        Each message's transmission number in the block (-1: the open one from before);
        None when no message is shared (every set is its sender's node).
    """
    slots = np.array(slot_of, dtype=np.int64)
    masks = np.left_shift(1, slots[senders])
    if not shared.any():
        return masks, open_mask, open_chans, None
    number = np.cumsum(fresh) - 1
    if not open_mask:
        shared = shared & (number >= 0)  # the last transmission is closed: not joined
    joined = np.flatnonzero(fresh | shared)
    tx = number[joined]
    starts = np.flatnonzero(np.diff(tx)) + 1
    starts = np.concatenate(([0], starts)) if tx.size else starts
    sets = np.bitwise_or.reduceat(np.left_shift(1, slots[chans[joined]]), starts)
    owners = tx[starts]
    if owners.size and owners[0] < 0:
        open_mask |= int(sets[0])
        open_chans = open_chans + chans[joined[tx < 0]].tolist()
        sets, owners = sets[1:], owners[1:]
    masks[owners] = sets
    return masks, open_mask, open_chans, number
