import { api, ApiError } from '../api.js';
import { h } from '../ui.js';

// Live recording from a device plugged into the machine running genulab serve.
export async function render(view, _params, ctx) {
  view.append(h('h1', {}, 'Live recording'));
  let ports = [];
  try {
    ports = await api('GET', '/api/live/ports');
  } catch (err) {
    if (!(err instanceof ApiError && err.status === 404)) throw err;
  }
  if (!ctx.isCurrent()) return;
  if (!ports.length) {
    view.append(h('p', { class: 'card muted', id: 'live-no-device' },
      'No Xsens station, dongle or MTi is connected to the genulab server. Plug it into the computer running genulab, then reload this page.'));
  }
}
