// The dashboard's router: hash routes → page modules. Each page renders into <main id="view"> and
// resolves when its data is loaded (body[data-ready="1"]), so tests and users know when it is complete.
import { api, ApiError } from './api.js';
import { showError } from './ui.js';
import * as login from './pages/login.js';
import * as patients from './pages/patients.js';
import * as patient from './pages/patient.js';
import * as upload from './pages/upload.js';
import * as session from './pages/session.js';
import * as live from './pages/live.js';

const ROUTES = [
  [/^#\/login$/, 'login', login],
  [/^#\/patients$/, 'patients', patients],
  [/^#\/patients\/(\d+)$/, 'patient', patient],
  [/^#\/patients\/(\d+)\/upload$/, 'upload', upload],
  [/^#\/sessions\/(\d+)$/, 'session', session],
  [/^#\/live$/, 'live', live],
];

export const state = { me: null, checked: false };
let renderToken = 0;

async function whoAmI() {
  // /api/auth/session answers 200 either way (no console error for a logged-out visitor)
  state.me = (await api('GET', '/api/auth/session')).user;
  state.checked = true;
  return state.me;
}

function chrome() {
  const logged = Boolean(state.me);
  document.getElementById('main-nav').hidden = !logged;
  document.getElementById('user-box').hidden = !logged;
  document.getElementById('user-label').textContent = logged ? `${state.me.email} · ${state.me.clinic.name}` : '';
  for (const a of document.querySelectorAll('#main-nav a')) {
    a.toggleAttribute('aria-current', location.hash.startsWith(a.getAttribute('href')));
    if (a.hasAttribute('aria-current')) a.setAttribute('aria-current', 'page');
  }
}

export async function route() {
  const token = ++renderToken;
  const hash = location.hash || '#/patients';
  document.body.dataset.ready = '0';
  showError('');
  const view = document.getElementById('view');
  try {
    if (!state.checked) await whoAmI();
    let match = ROUTES.find(([re]) => re.test(hash));
    if (!match) { location.replace('#/patients'); return; }
    if (!state.me && match[1] !== 'login') { location.replace('#/login'); return; }
    if (state.me && match[1] === 'login') { location.replace('#/patients'); return; }
    const [re, name, page] = match;
    const params = hash.match(re).slice(1).map(Number);
    document.body.dataset.page = name;
    chrome();
    view.replaceChildren();
    await page.render(view, params, { isCurrent: () => token === renderToken, state });
    if (token !== renderToken) return;
    document.body.dataset.ready = '1';
  } catch (err) {
    if (token !== renderToken) return;
    if (err instanceof ApiError && err.status === 401) {
      state.me = null;
      chrome();
      location.replace('#/login');
      return;
    }
    showError(err instanceof ApiError && err.status === 404
      ? `Not found: ${err.message}. It does not exist, or it belongs to another clinic.`
      : `Something went wrong: ${err.message}`);
    view.replaceChildren();
    document.body.dataset.ready = '1';
  }
}

export function navigate(hash) {
  if (location.hash === hash) route(); else location.hash = hash;
}

window.addEventListener('hashchange', route);
window.addEventListener('unhandledrejection', (e) => {
  showError(`Something went wrong: ${e.reason && e.reason.message ? e.reason.message : e.reason}`);
});
document.getElementById('logout-button').addEventListener('click', async () => {
  try { await api('POST', '/api/auth/logout'); } catch (err) { /* already logged out */ }
  state.me = null;
  state.checked = true;
  chrome();
  location.hash = '#/login';
});

route();
